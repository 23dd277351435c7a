"""What an ABS ECU must estimate: the vehicle's speed and acceleration, and the wheel loads,
from its four wheel-speed sensors, its inertial sensor and its own nominal vehicle data;
and whether each of those sensors can still be believed (see docs/estimation.md).

Vehicle speed: a two-state Kalman filter on (speed v, accelerometer offset b). The
accelerometer's specific force f = dv/dt + g sin(theta) + bias is integrated (its known
filter lag compensated), so b carries the sensor's bias and the road's grade together.
Wheel speeds bound it from below (no braked wheel turns faster than the vehicle moves;
one that reads implausibly fast is ignored), and a wheel that rolls free measures it. While
every wheel slips (a continuous slip controller keeps them all about 12 % below the vehicle)
nothing measures v: the filter's own variance says when its estimate has become too
uncertain, and it then releases one rear wheel for a few milliseconds (a *probe*, as
production ABS does on all-wheel slip) to read the speed off a free-rolling wheel.

Wheel loads: the static split of the nominal mass plus load transfer from the measured
specific forces through the nominal CG height, wheelbase and track, lagged like the body's
pitch and roll.

Sensor monitoring (plausibility, as an ECU's): a wheel sensor is lost when it reads zero
for longer than a released wheel takes to spin up while the vehicle moves, when its reading
freezes, or when it jumps by more than any wheel can in one period more than a few times;
the inertial sensor is faulty when its longitudinal reading disagrees with the wheels' own
forces (brake torque and wheel acceleration, the "virtual accelerometer") for longer than a
transient. A lost wheel is ignored; the controllers react to the flags (see base.py).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, NamedTuple

import numpy as np

from abs_hil.contract.messages import ESTIMATED, TRUTH_INPUTS, WHEELS_ONLY, Measurement, VehicleEstimate
from abs_hil.core.compiled import compiled
from abs_hil.core.layout import offsets, pack, size
from abs_hil.core.loads import GRAVITY, transferred_wheel_loads
from abs_hil.core.tire import tire_force_x

if TYPE_CHECKING:
    from abs_hil.controllers.base import ControllerConfig

#: The ``releasable`` mask of an actuator that can release every wheel at any time.
ALL_WHEELS = 0b1111
#: A wheel the actuator could not empty at once is probed only when the speed's std exceeds
#: this many times ``probe_sigma``.
PROBE_URGENT = 2.0
#: The nominal wheel load never drops below this [N] (no wheel lift).
NOMINAL_FZ_MIN_N = 50.0
KMH = 1.0 / 3.6
#: A wheel's spike that implies a road force beyond this many times its load is implausible.
IMPLAUSIBLE_FORCE = 1.5
#: The accelerometer's disagreement with the wheels' forces is filtered over this long [s].
RESIDUAL_FILTER_S = 0.3
#: The car's load is unknown to the ECU: over the first ``MASS_LEARN_S`` of braking harder
#: than ``MASS_LEARN_DECEL_MPS2`` it learns how the accelerometer's reading scales against the
#: wheels' forces over the nominal mass (the nominal over the true mass, least squares),
#: within ``MASS_SCALE_RANGE`` (a car from 10 % lighter to 1.7 times its nominal mass) ...
MASS_LEARN_S = 0.3
MASS_LEARN_DECEL_MPS2 = 2.0
MASS_SCALE_RANGE = (0.6, 1.1)
#: The accelerometer reads less than this [m/s^2] while the car cruises (a grade's share).
CRUISE_ACCEL_MPS2 = 2.0
#: A blind start (an ECU that starts while the car brakes) releases every wheel this long at most [s].
BLIND_START_S = 0.2
#: ... knows the speed only this well [m/s] (the first free wheel's reading is then believed) ...
BLIND_SPEED_SIGMA_MPS = 50.0
#: ... and knows the accelerometer's offset (bias and grade) only this well [m/s^2].
BLIND_OFFSET_PRIOR_MPS2 = 0.5
#: A wheel whose sensor is lost is released this long [s] before it follows its partner.
LOST_RELEASE_S = 0.06
#: The speed estimate's floor [m/s]: the slip of a stopped car is not defined.
MIN_SPEED_MPS = 0.05
#: At most this many periods are predicted through a gap of lost cycles: the most the
#: sensor frames' 4-bit alive counter can tell.
MAX_GAP_PERIODS = 15
#: The lateral velocity estimate forgets over this long [s] (nothing measures it).
LATERAL_LEAK_S = 1.0
#: Above this yaw rate [rad/s] the front wheels do not measure the vehicle's speed.
YAWING_RAD_S = 0.1
#: A wheel measures the vehicle's speed while its acceleration is within this of the
#: vehicle's [m/s^2] ...
PROBE_SETTLED_MPS2 = 12.0
#: ... and its road force is under this share of its load (a braked wheel is not read).
FREE_WHEEL_FORCE = 0.15


@dataclass(frozen=True)
class NominalVehicle:
    """The ECU's own data of the car it is calibrated for (Table 2 and the stated values the
    plant's defaults use): not the plant's, so a loaded car or another tyre is its error."""

    mass_kg: float = 1100.0
    cg_height_m: float = 0.55
    lf_m: float = 1.165
    lr_m: float = 1.165
    tw_m: float = 0.740
    roll_share_front: float = 0.55
    load_transfer_tau_s: float = 0.05
    air_density_kgm3: float = 1.2
    drag_area_m2: float = 0.66
    tone_wheel_teeth: int = 48
    accel_filter_lag_s: float = 0.01  # its inertial sensor's filter (the sensor's data sheet)
    accel_noise_mps2: float = 0.02


class EstimatorParams(NamedTuple):
    """The estimator's parameter vector (slot widths; see core/layout.py)."""

    period: int = 1  # the control period [s]
    r_eff: int = 1  # nominal rolling radius [m]
    wheel_inertia: int = 1  # nominal J [kg m^2]
    mass: int = 1  # nominal mass [kg]
    cg_height: int = 1  # [m]
    lf: int = 1  # [m]
    lr: int = 1  # [m]
    tw: int = 1  # half track [m]
    roll_share_front: int = 1
    load_lag: int = 1  # the body's pitch and roll settling [s]
    drag: int = 1  # nominal 0.5 rho Cd A [kg/m]
    accel_lag: int = 1  # the inertial sensor's filter lag [s]
    accel_noise: int = 1  # its noise per sample [m/s^2]
    offset_walk: int = 1  # how fast its offset (bias + grade) may wander [m/s^2 per sqrt(s)]
    offset_prior: int = 1  # the offset's std at the start, learned while cruising [m/s^2]
    wheel_noise: int = 1  # a free-rolling wheel's speed as a measurement, relative std
    probe_sigma: int = 1  # probe when the speed's std exceeds this fraction of it
    probe_gap: int = 1  # at least this long between probes [s]
    probe_max: int = 1  # give a probe up after this long [s]
    probe_min_speed: int = 1  # no probes below this speed [m/s]
    noisy_jumps: int = 1  # this many larger steps (leaky count) and the sensor is noisy
    zero_confirm: int = 1  # a wheel without brake torque reading 0 this long while the car moves: lost [s]
    stuck_time: int = 1  # a reading frozen this long (at least): lost [s]
    check_speed: int = 1  # the monitoring judges zero and frozen readings above this speed [m/s]
    pitch: int = 1  # the tone wheel's pitch [rad]
    virtual_threshold: int = 1  # accelerometer against the wheels' forces, beyond this [m/s^2] ...
    virtual_confirm: int = 1  # ... for this long: the inertial sensor is faulty [s]


class EstimatorMemory(NamedTuple):
    """The estimator's state (slot widths)."""

    started: int = 1
    run_start_seen: int = 1  # 1: the ECU saw the stop begin (so it was cruising just before)
    blind_until: int = 1  # a blind start releases its wheels until then, or until one is read [s]
    blind_wheels: int = 1  # bit i: wheel i is released in the blind start
    v: int = 1  # speed estimate [m/s]
    b: int = 1  # offset estimate [m/s^2]
    p_vv: int = 1  # covariance
    p_vb: int = 1
    p_bb: int = 1
    accel_prev: int = 1  # the last accelerometer reading [m/s^2]
    accel_ref: int = 1  # the acceleration estimate dvx/dt [m/s^2]
    vy: int = 1  # the lateral velocity estimate [m/s]
    fx_load: int = 1  # specific forces as the loads see them (lagged) [m/s^2]
    fy_load: int = 1
    probe_wheel: int = 1  # -1: none
    probe_t: int = 1  # into the probe [s]
    probe_end: int = 1  # when the last probe ended [s]
    probes: int = 1  # probes started
    wheel_readings: int = 1  # free-rolling wheels' readings (probed or not) taken
    rejected_readings: int = 1  # readings not believed in a row
    next_probe: int = 1  # the rear wheel to probe next (2 or 3)
    virtual_model: int = 1  # the wheels' specific force, lagged like the sensor [m/s^2]
    mass_scale: int = 1  # nominal over true mass, learned (MASS_LEARN_S): the virtual force's scale
    mass_learn_t: int = 1  # braking seen for learning it [s]
    mass_sum_av: int = 1  # sum of accelerometer x virtual force over it
    mass_sum_vv: int = 1  # sum of virtual force squared
    virtual_residual: int = 1  # accelerometer minus it, filtered [m/s^2]
    virtual_t: int = 1  # how long the residual has been beyond the threshold [s]
    inertial_fault: int = 1
    inertial_fault_t: int = 1  # when it was found [s] (nan: not)
    t_prev: int = 1  # the last cycle's time [s]
    omega_prev: int = 4  # per wheel: the last reading [rad/s]
    omega_prev2: int = 4  # the one before [rad/s]
    torque_prev2: int = 4  # the torque commanded the period before last [N m]
    torque_prev3: int = 4  # and the one before that [N m]
    radius: int = 4  # tyre tolerance compensation (learned at the start)
    zero_t: int = 4  # how long a released wheel has read 0 while the car moves [s]
    same_t: int = 4  # how long the reading has been frozen [s]
    jumps: int = 4  # leaky count of implausible steps
    lost: int = 4  # 1: the sensor is lost
    lost_t: int = 4  # when it was lost [s] (nan: not)
    held: int = 4  # 1: this cycle's reading is a held last value (its frame was lost), or a
    # cycle was lost before it: it is no new sample, so it is neither judged nor used
    decel_seen: int = 1  # the highest (filtered) deceleration of this stop [m/s^2]


PARAMS, MEMORY = offsets(EstimatorParams), offsets(EstimatorMemory)


class EstimateOut(NamedTuple):
    """The output vector."""

    v: int = 1
    a: int = 1
    fz: int = 4
    cap: int = 4  # per wheel, a torque cap [N m] (0 on a probed wheel, inf elsewhere)
    omega: int = 4  # the wheel speeds, tyre tolerance compensated [rad/s]
    wheel_faults: int = 1  # bitmask
    inertial_fault: int = 1
    decel_seen: int = 1
    suspect: int = 1  # bitmask: wheels reading 0 while released and the car moves (lost, or locked)


OUT = offsets(EstimateOut)


@compiled
def nominal_wheel_loads(params: np.ndarray, fx_mps2: float, fy_mps2: float) -> tuple[float, float, float, float]:
    """Fz of FL, FR, RL, RR [N] from the nominal vehicle data and the specific forces: the
    static split plus longitudinal and lateral load transfer."""
    return transferred_wheel_loads(
        params[PARAMS.mass],
        params[PARAMS.cg_height],
        params[PARAMS.lf],
        params[PARAMS.lr],
        params[PARAMS.tw],
        params[PARAMS.roll_share_front],
        NOMINAL_FZ_MIN_N,
        GRAVITY,
        fx_mps2,
        fy_mps2,
    )


#: A wheel whose sensor is lost is braked with at most this share of the torque the road
#: took at the highest deceleration of the stop.
BLIND_SHARE = 0.8


@compiled
def blind_wheel_torque(decel_seen_mps2: float, fz: float, r_eff: float) -> float:
    """The most a wheel without a sensor may be braked [N m]: ``BLIND_SHARE`` of what the road
    takes from it at the highest deceleration the stop has shown (mu = a / g, times its load
    and radius). Without feedback of its own it must stay well on the stable side of the
    tyre's peak, where a torque above the road's would lock it. The stop's highest
    deceleration, not the present one: braked less, the car decelerates less, and a cap
    that followed the present deceleration would shrink with every cycle."""
    return BLIND_SHARE * decel_seen_mps2 / GRAVITY * fz * r_eff


@compiled
def kalman_speed_update(memory: np.ndarray, measured_mps: float, variance: float) -> None:
    """Correct (v, b) by one measurement of v with the given variance."""
    p_vv, p_vb, p_bb = memory[MEMORY.p_vv], memory[MEMORY.p_vb], memory[MEMORY.p_bb]
    s = p_vv + variance
    k_v, k_b = p_vv / s, p_vb / s
    innovation = measured_mps - memory[MEMORY.v]
    memory[MEMORY.v] += k_v * innovation
    memory[MEMORY.b] += k_b * innovation
    memory[MEMORY.p_vv] = (1.0 - k_v) * p_vv
    memory[MEMORY.p_vb] = (1.0 - k_v) * p_vb
    memory[MEMORY.p_bb] = p_bb - k_b * p_vb


@compiled
def start_estimate(
    memory: np.ndarray, t_s: float, omega: tuple, accel_x: float, accel_y: float, params: np.ndarray
) -> None:
    """The first cycle. Before the brake acts the car cruises, so the wheels roll free and
    give the speed and each tyre's tolerance against the others (a tyre within 1 % is taken
    as nominal, one beyond 15 % as implausible), and the accelerometer reads its offset
    alone (at a steady speed dv/dt = 0: what it reads is its bias and the grade's
    g sin(theta), as an ECU learns it while driving). An ECU that starts while the car
    already brakes (it was restarted: the accelerometer reads a deceleration, or the wheels
    disagree) knows neither: the fastest wheel is a lower bound, and it releases every
    wheel until one rolls free and can be read (a *blind start*, at most ``BLIND_START_S``).
    One that saw the stop begin and lost only its first cycles has braked for a few cycles
    only: it releases just the rear wheels, and the front wheels stay controlled."""
    r_eff = params[PARAMS.r_eff]
    speeds = np.sort(np.array(omega)) * r_eff
    median = 0.5 * (speeds[1] + speeds[2])
    cruising = abs(accel_x) < CRUISE_ACCEL_MPS2 and speeds[3] <= 1.2 * speeds[0] + 0.5
    for i in range(4):
        ratio = median / (omega[i] * r_eff) if omega[i] > 0.0 else 1.0
        memory[MEMORY.radius + i] = ratio if cruising and 0.01 <= abs(ratio - 1.0) <= 0.15 else 1.0
        memory[MEMORY.omega_prev + i] = memory[MEMORY.omega_prev2 + i] = omega[i]
        memory[MEMORY.lost_t + i] = math.nan
    if cruising:
        memory[MEMORY.v], memory[MEMORY.b] = median, accel_x
        memory[MEMORY.p_vv] = (params[PARAMS.wheel_noise] * median) ** 2
        memory[MEMORY.p_bb] = params[PARAMS.offset_prior] ** 2
    else:
        memory[MEMORY.v], memory[MEMORY.b] = max(speeds[3], MIN_SPEED_MPS), 0.0
        memory[MEMORY.p_bb] = BLIND_OFFSET_PRIOR_MPS2**2
        memory[MEMORY.p_vv] = BLIND_SPEED_SIGMA_MPS**2  # it may be much faster than any wheel
        memory[MEMORY.blind_until] = t_s + BLIND_START_S
        # seen from the start, it brakes only since a few cycles: the rear wheels alone find the speed
        memory[MEMORY.blind_wheels] = 12.0 if memory[MEMORY.run_start_seen] else 15.0
    memory[MEMORY.p_vb] = 0.0
    memory[MEMORY.accel_prev] = memory[MEMORY.accel_ref] = accel_x
    memory[MEMORY.fx_load], memory[MEMORY.fy_load] = accel_x, accel_y
    memory[MEMORY.virtual_model] = accel_x
    memory[MEMORY.mass_scale] = 1.0
    memory[MEMORY.probe_wheel] = -1.0
    memory[MEMORY.probe_end] = -1.0
    memory[MEMORY.next_probe] = 2.0
    memory[MEMORY.inertial_fault_t] = math.nan
    memory[MEMORY.started] = 1.0


@compiled
def monitor_wheels(
    memory: np.ndarray, omega: tuple, torque_prev: tuple, driver: tuple, t_s: float, params: np.ndarray
) -> None:
    """Wheel-sensor plausibility for this cycle; a sensor found implausible is lost for good.

    A zero reading counts while the car moves (the estimate and another valid wheel both above
    the check speed: a car whose other wheels all read low may be stopping) and the wheel's
    brake torque is under half of what the road can take back (mu from the accelerometer's
    specific force, the road's forces without the grade's, times its estimated load times
    r): such a wheel must spin up within the confirmation time. A frozen reading counts
    while the car moves; a spike no brake torque change and road force can explain counts
    always (three, and the sensor is noisy), and the count leaks away. The actual brake
    torque is not known (an actuator lags its command, and over a bus the plant keeps the
    last command when one comes late): the range of the last three commands bounds its
    change, a lag or a held command cannot make a larger one."""
    ts, r_eff = params[PARAMS.period], params[PARAMS.r_eff]
    check = params[PARAMS.check_speed]
    mu = max(abs(memory[MEMORY.fx_load]) / GRAVITY, 0.05)  # the road's share: grade is no friction
    fz = nominal_wheel_loads(params, memory[MEMORY.fx_load], memory[MEMORY.fy_load])
    for i in range(4):
        if memory[MEMORY.lost + i] or memory[MEMORY.held + i]:
            continue
        others = 0.0
        for k in range(4):
            if k != i and not memory[MEMORY.lost + k]:
                others = max(others, omega[k] * r_eff)
        moving = memory[MEMORY.v] > check and others > check
        w, w_prev = omega[i], memory[MEMORY.omega_prev + i]
        jumps = memory[MEMORY.jumps + i] - ts / 0.05  # the count leaks one step per 50 ms
        # a spike: the wheel's acceleration changes between two periods by more than the
        # change of brake torque and any road's force (IMPLAUSIBLE_FORCE times the load) can
        # explain (eq. 3-6; only while it turns: a locked wheel's brake holds it by friction)
        w_prev2 = memory[MEMORY.omega_prev2 + i]
        t1, t2, t3 = torque_prev[i], memory[MEMORY.torque_prev2 + i], memory[MEMORY.torque_prev3 + i]
        change = max(t1, t2, t3) - min(t1, t2, t3) + r_eff * IMPLAUSIBLE_FORCE * fz[i]
        bound = ts * change / params[PARAMS.wheel_inertia] + 1.0
        if w > 0.0 and w_prev > 0.0 and w_prev2 > 0.0 and abs(w - 2.0 * w_prev + w_prev2) > bound:
            jumps += 1.0
        memory[MEMORY.jumps + i] = max(jumps, 0.0)
        released = torque_prev[i] < 0.5 * mu * fz[i] * r_eff
        if w > 0.0:
            memory[MEMORY.zero_t + i] = 0.0
        elif moving and released:
            memory[MEMORY.zero_t + i] += ts
        frozen = w > 0.0 and w == w_prev
        memory[MEMORY.same_t + i] = memory[MEMORY.same_t + i] + ts if frozen else 0.0
        stuck_after = max(params[PARAMS.stuck_time], 3.0 * params[PARAMS.pitch] / w) if w > 0.0 else math.inf
        if (
            memory[MEMORY.jumps + i] >= params[PARAMS.noisy_jumps]
            or memory[MEMORY.zero_t + i] > params[PARAMS.zero_confirm]
            or (moving and memory[MEMORY.same_t + i] > stuck_after)
        ):
            memory[MEMORY.lost + i] = 1.0
            memory[MEMORY.lost_t + i] = t_s


@compiled
def virtual_specific_force(
    memory: np.ndarray, omega: tuple, torque_prev: tuple, params: np.ndarray
) -> tuple[float, bool]:
    """The specific force the wheels' own dynamics imply [m/s^2]: each wheel's road force
    Fx_i = -(T_b,i + J dw_i/dt) / r (eq. 3-6 solved for the force) over the nominal mass, plus
    nominal drag; and whether it holds this cycle (every sensor valid, no wheel locked, where
    the brake's static friction, not the road, sets the torque)."""
    ts, r_eff, j = params[PARAMS.period], params[PARAMS.r_eff], params[PARAMS.wheel_inertia]
    v = memory[MEMORY.v]
    force = 0.0
    for i in range(4):
        w = omega[i]
        w_prev = memory[MEMORY.omega_prev + i]  # 0 after a held reading: no step to judge
        if memory[MEMORY.lost + i] or memory[MEMORY.held + i] or w_prev <= 0.0 or w <= 0.0 or w * r_eff < 0.4 * v:
            return 0.0, False
        dw = (w - w_prev) / ts
        force -= (torque_prev[i] + j * dw) / r_eff
    return (force - params[PARAMS.drag] * v * v) / params[PARAMS.mass], True


@compiled
def monitor_inertial(
    memory: np.ndarray, accel_x: float, virtual: float, valid: bool, t_s: float, params: np.ndarray
) -> None:
    """The accelerometer against the wheels' forces (both through the sensor's lag, then a
    ``RESIDUAL_FILTER_S`` filter, slow enough that an actuator lagging its command, whose
    torque the ECU takes for the command's, averages out), the forces scaled by the car's
    mass as learned over the first braking (``MASS_LEARN_S``: a laden car's wheels take more
    force for the same deceleration; a bias step afterwards is an offset, not a scale):
    beyond the threshold for the confirmation time, it is faulty."""
    if memory[MEMORY.inertial_fault] or not valid:
        return
    ts = params[PARAMS.period]
    lag = params[PARAMS.accel_lag]
    gain = 1.0 if lag <= 0.0 else -math.expm1(-ts / lag)
    memory[MEMORY.virtual_model] += (virtual - memory[MEMORY.virtual_model]) * gain
    model = memory[MEMORY.virtual_model]
    if memory[MEMORY.mass_learn_t] < MASS_LEARN_S and model < -MASS_LEARN_DECEL_MPS2:
        memory[MEMORY.mass_learn_t] += ts
        memory[MEMORY.mass_sum_av] += accel_x * model
        memory[MEMORY.mass_sum_vv] += model * model
        low, high = MASS_SCALE_RANGE
        memory[MEMORY.mass_scale] = min(max(memory[MEMORY.mass_sum_av] / memory[MEMORY.mass_sum_vv], low), high)
    residual = accel_x - memory[MEMORY.mass_scale] * model
    memory[MEMORY.virtual_residual] += (residual - memory[MEMORY.virtual_residual]) * -math.expm1(
        -ts / RESIDUAL_FILTER_S
    )
    if abs(memory[MEMORY.virtual_residual]) > params[PARAMS.virtual_threshold]:
        memory[MEMORY.virtual_t] += ts
    else:
        memory[MEMORY.virtual_t] = 0.0
    if memory[MEMORY.virtual_t] > params[PARAMS.virtual_confirm]:
        memory[MEMORY.inertial_fault] = 1.0
        memory[MEMORY.inertial_fault_t] = t_s


@compiled
def predict_speed(
    memory: np.ndarray, accel_x: float, accel_y: float, yaw_rate: float, virtual: float, valid: bool, params: np.ndarray
) -> None:
    """The Kalman prediction over one period: the accelerometer less the offset, its filter
    lag compensated (its reading's change times the lag, a lead that telescopes rather than
    amplifying noise), plus the yaw's share r vy of the body's dvx/dt (the accelerometer turns
    with the car; vy from the lateral reading, dvy/dt = a_y - r vx, leaking to 0 over
    ``LATERAL_LEAK_S``, as no sensor measures it); with the inertial sensor faulty, the wheels'
    forces instead."""
    ts = params[PARAMS.period]
    b, vy = memory[MEMORY.b], memory[MEMORY.vy]
    memory[MEMORY.vy] = (vy + ts * (accel_y - yaw_rate * memory[MEMORY.v])) * math.exp(-ts / LATERAL_LEAK_S)
    if memory[MEMORY.inertial_fault]:  # the wheels' forces over the mass learned for them
        virtual_scaled = memory[MEMORY.mass_scale] * virtual
        accel = (virtual_scaled - b if valid else memory[MEMORY.accel_ref] - yaw_rate * vy) + yaw_rate * vy
        memory[MEMORY.v] += ts * accel
        memory[MEMORY.p_vv] += (ts * 1.0) ** 2  # the wheels' force is a noisier accelerometer
    else:
        accel = accel_x - b + yaw_rate * vy
        memory[MEMORY.v] += ts * accel + params[PARAMS.accel_lag] * (accel_x - memory[MEMORY.accel_prev])
        p_vb, p_bb = memory[MEMORY.p_vb], memory[MEMORY.p_bb]
        memory[MEMORY.p_vv] += -2.0 * ts * p_vb + ts * ts * p_bb + (ts * params[PARAMS.accel_noise]) ** 2
        memory[MEMORY.p_vb] = p_vb - ts * p_bb
        memory[MEMORY.p_bb] = p_bb + ts * params[PARAMS.offset_walk] ** 2
    memory[MEMORY.v] = max(memory[MEMORY.v], MIN_SPEED_MPS)
    memory[MEMORY.accel_ref] = accel


@compiled
def wheel_usable(memory: np.ndarray, i: int) -> bool:
    """Whether wheel i's reading may inform the speed estimate: a new sample, not lost, not
    frozen this cycle, no implausible step pending."""
    return (
        not memory[MEMORY.lost + i]
        and not memory[MEMORY.held + i]
        and memory[MEMORY.same_t + i] == 0.0
        and memory[MEMORY.jumps + i] < 0.5
    )


@compiled
def wheel_speed_at_cg(memory: np.ndarray, omega: tuple, i: int, yaw_rate: float, params: np.ndarray) -> float:
    """Wheel i's speed as the vehicle's forward speed at the CG [m/s]: its reading with the
    tyre tolerance compensated, less the yaw's share (a wheel at lateral offset y moves at
    vx - r y, eq. 8-11; the left wheels sit at +t_w). NaN for a front wheel while the car
    yaws: a steered wheel's rolling speed then carries the steering angle times the lateral
    motion, and an ABS ECU has no steering angle."""
    if i < 2 and abs(yaw_rate) > YAWING_RAD_S:
        return math.nan
    y = params[PARAMS.tw] if i % 2 == 0 else -params[PARAMS.tw]
    return omega[i] * memory[MEMORY.radius + i] * params[PARAMS.r_eff] + yaw_rate * y


@compiled
def correct_from_wheels(memory: np.ndarray, omega: tuple, yaw_rate: float, t_s: float, params: np.ndarray) -> None:
    """The wheels' speeds as a lower bound on the vehicle's: the fastest plausible wheel (not
    lost, and not faster than the estimate by more than its uncertainty allows, as a frozen
    or spare-tyre wheel may be) corrects the estimate upwards. In a blind start it only
    raises it: a released wheel spinning up says the car is at least that fast, not how much
    faster."""
    v = memory[MEMORY.v]
    limit = v + 3.0 * math.sqrt(memory[MEMORY.p_vv]) + 0.02 * v + 0.3
    fastest = -1.0
    for i in range(4):
        if not wheel_usable(memory, i):
            continue
        speed = wheel_speed_at_cg(memory, omega, i, yaw_rate, params)
        if fastest < speed <= limit:  # False for NaN
            fastest = speed
    if fastest > v and t_s < memory[MEMORY.blind_until]:
        memory[MEMORY.v] = fastest
    elif fastest > v:
        kalman_speed_update(memory, fastest, (params[PARAMS.wheel_noise] * fastest) ** 2)


@compiled
def free_wheel_slip(memory: np.ndarray, k: int, torque_nm: float, accel_mps2: float, params: np.ndarray) -> float:
    """The slip left on a wheel that rolls nearly free, or NaN if it does not: its road force
    (eq. 3-6 solved for it, from the torque the ECU left on it and its acceleration) must be
    under ``FREE_WHEEL_FORCE`` of its estimated load (a wheel at the tyre's peak on any road
    carries more), and then over the tyre's slip stiffness (the nominal tyre's at that load,
    scaled by the friction the vehicle's deceleration shows) it is the slip."""
    r_eff, j = params[PARAMS.r_eff], params[PARAMS.wheel_inertia]
    force = -(torque_nm + j * accel_mps2 / r_eff) / r_eff
    fz = nominal_wheel_loads(params, memory[MEMORY.fx_load], memory[MEMORY.fy_load])[k]
    if abs(force) > FREE_WHEEL_FORCE * fz:
        return math.nan
    mu = max(abs(memory[MEMORY.accel_ref]) / GRAVITY, 0.1)
    stiffness = -mu * tire_force_x(-0.005, fz, 1.0) / 0.005
    return min(force / stiffness, 0.0)


@compiled
def read_free_wheels(memory: np.ndarray, omega: tuple, yaw_rate: float, torque_prev: tuple, params: np.ndarray) -> bool:
    """Any wheel rolling (nearly) free measures the vehicle's speed: its acceleration is
    within ``PROBE_SETTLED_MPS2`` of the vehicle's (it is not spinning up or locking) and its
    road force, from the torque the ECU left on it and its acceleration, shows little slip
    (which then corrects the reading). A reading beyond 4 sigma of the estimate is not
    believed, unless it is a probe's, or a second free wheel's in the same cycle, and that
    happened twice before in a row (the estimate, not the wheels, is off: one frozen wheel
    never agrees with another).
    True if the probed wheel was read."""
    ts, r_eff, v = params[PARAMS.period], params[PARAMS.r_eff], memory[MEMORY.v]
    probe_read = False
    doubted = 0  # free wheels this cycle whose reading was not believed
    for k in range(4):
        if not wheel_usable(memory, k) or omega[k] <= 0.0:
            continue
        accel = r_eff * (omega[k] - memory[MEMORY.omega_prev + k]) / ts
        if abs(accel - memory[MEMORY.accel_ref]) > PROBE_SETTLED_MPS2:
            continue
        residual = free_wheel_slip(memory, k, torque_prev[k], accel, params)
        if math.isnan(residual):
            continue  # braked: its slip is the controller's, not a measurement
        speed = wheel_speed_at_cg(memory, omega, k, yaw_rate, params) / (1.0 + residual)
        if math.isnan(speed):
            continue
        # the correction is as uncertain as it is large (mu under this wheel may not be the car's)
        variance = (params[PARAMS.wheel_noise] * speed) ** 2 + 0.05**2 + (residual * speed) ** 2
        innovation = speed - v
        if innovation * innovation > 16.0 * (memory[MEMORY.p_vv] + variance):
            # a probe's wheel, or two free wheels at once, a third time in a row: believe them
            agreeing = k == int(memory[MEMORY.probe_wheel]) or doubted >= 1
            doubted += 1
            if not agreeing:
                continue
            memory[MEMORY.rejected_readings] += 1.0
            if memory[MEMORY.rejected_readings] <= 2.0:
                continue
            memory[MEMORY.p_vv] += innovation * innovation
        memory[MEMORY.rejected_readings] = 0.0
        kalman_speed_update(memory, speed, variance)
        memory[MEMORY.wheel_readings] += 1.0
        memory[MEMORY.blind_until] = 0.0  # the speed is known
        probe_read = probe_read or k == int(memory[MEMORY.probe_wheel])
    return probe_read


@compiled
def run_probe(
    memory: np.ndarray,
    probe_read: bool,
    driver: tuple,
    t_s: float,
    bypassed: bool,
    releasable: int,
    params: np.ndarray,
) -> None:
    """Start or end a probe: when the estimate has become too uncertain, release a rear
    wheel until it has been read (or for at most ``probe_max``). ``releasable``: bit i, the
    actuator could empty wheel i's brake now (a modulator whose accumulator is full cannot:
    such a probe would cost braking and read nothing)."""
    ts, v = params[PARAMS.period], memory[MEMORY.v]
    k = int(memory[MEMORY.probe_wheel])
    if k >= 0:
        memory[MEMORY.probe_t] += ts
        if probe_read or bypassed or memory[MEMORY.probe_t] >= params[PARAMS.probe_max] or memory[MEMORY.lost + k]:
            memory[MEMORY.probe_wheel] = -1.0
            memory[MEMORY.probe_end] = t_s
        return
    lost = 0
    for i in range(4):
        lost += int(memory[MEMORY.lost + i])
    braking = driver[0] + driver[1] + driver[2] + driver[3] > 0.0
    sigma = math.sqrt(memory[MEMORY.p_vv])
    uncertain = sigma > params[PARAMS.probe_sigma] * v
    # a wheel the actuator could not empty is probed only once the estimate is twice as uncertain
    usable = ALL_WHEELS if sigma > PROBE_URGENT * params[PARAMS.probe_sigma] * v else releasable
    if (
        braking
        and not bypassed
        and uncertain
        and lost <= 1
        and v > params[PARAMS.probe_min_speed]
        and t_s - memory[MEMORY.probe_end] >= params[PARAMS.probe_gap]
    ):
        k = int(memory[MEMORY.next_probe])
        if memory[MEMORY.lost + k] or not (usable >> k) & 1:
            k = 5 - k  # the other rear wheel
        if memory[MEMORY.lost + k] or not (usable >> k) & 1:
            return
        memory[MEMORY.next_probe] = 5.0 - k
        memory[MEMORY.probe_wheel] = k
        memory[MEMORY.probe_t] = 0.0
        memory[MEMORY.probes] += 1.0


@compiled
def estimate_vehicle(
    memory: np.ndarray,
    out: np.ndarray,
    t_s: float,
    omega: tuple,
    accel_x: float,
    accel_y: float,
    yaw_rate: float,
    torque_prev: tuple,
    driver: tuple,
    held: int,
    bypassed: bool,
    releasable: int,
    params: np.ndarray,
) -> None:
    """One control cycle of the estimator and the sensor monitoring; results in ``out``.

    ``held``: bit i, wheel i's reading is a held last value. ``bypassed``: the modulator is
    in its failsafe (the driver brakes every wheel): no probe can release a wheel;
    ``releasable``: bit i, the actuator could release wheel i now (see ``run_probe``). Over a
    lost cycle (``t_s`` a period or more later than expected) the speed is predicted through
    the gap on readings interpolated from the last one to this one, and no wheel's step is
    judged: it spans the gap."""
    ts = params[PARAMS.period]
    periods = 1
    if memory[MEMORY.started]:
        periods = min(max(round((t_s - memory[MEMORY.t_prev]) / ts), 1), MAX_GAP_PERIODS)
    for i in range(4):
        memory[MEMORY.held + i] = 1.0 if periods > 1 or (held >> i) & 1 else 0.0
    memory[MEMORY.t_prev] = t_s
    if not memory[MEMORY.started]:
        start_estimate(memory, t_s, omega, accel_x, accel_y, params)
    else:
        monitor_wheels(memory, omega, torque_prev, driver, t_s, params)
        virtual, valid = virtual_specific_force(memory, omega, torque_prev, params)
        monitor_inertial(memory, accel_x, virtual, valid, t_s, params)
        accel_before = memory[MEMORY.accel_prev]
        for k in range(1, periods + 1):  # through a gap: the readings in between interpolated
            accel_k = accel_x if k == periods else accel_before + (accel_x - accel_before) * k / periods
            predict_speed(memory, accel_k, accel_y, yaw_rate, virtual, valid, params)
            memory[MEMORY.accel_prev] = accel_k
        correct_from_wheels(memory, omega, yaw_rate, t_s, params)
        probe_read = read_free_wheels(memory, omega, yaw_rate, torque_prev, params)
        run_probe(memory, probe_read, driver, t_s, bypassed, releasable, params)
    gain = -math.expm1(-ts / params[PARAMS.load_lag])
    fx = accel_x if not memory[MEMORY.inertial_fault] else memory[MEMORY.accel_ref] + memory[MEMORY.b]
    memory[MEMORY.fx_load] += (fx - memory[MEMORY.fx_load]) * gain
    memory[MEMORY.fy_load] += (accel_y - memory[MEMORY.fy_load]) * gain
    memory[MEMORY.decel_seen] = max(memory[MEMORY.decel_seen], -memory[MEMORY.fx_load])
    faults = suspect = 0
    for i in range(4):
        suspect += int(memory[MEMORY.zero_t + i] > 0.0 and not memory[MEMORY.lost + i]) << i
        # after a held reading the wheel's history starts again (0: no sample to compare)
        memory[MEMORY.omega_prev2 + i] = 0.0 if memory[MEMORY.held + i] else memory[MEMORY.omega_prev + i]
        memory[MEMORY.torque_prev3 + i] = memory[MEMORY.torque_prev2 + i]
        memory[MEMORY.torque_prev2 + i] = torque_prev[i]
        memory[MEMORY.omega_prev + i] = 0.0 if memory[MEMORY.held + i] else omega[i]
        faults += int(memory[MEMORY.lost + i]) << i
    fz = nominal_wheel_loads(params, memory[MEMORY.fx_load], memory[MEMORY.fy_load])
    out[OUT.v], out[OUT.a] = memory[MEMORY.v], memory[MEMORY.accel_ref]
    probe = int(memory[MEMORY.probe_wheel])
    for i in range(4):
        out[OUT.fz + i] = fz[i]
        # a wheel whose sensor was just lost is released first: before it was found out it may
        # have been braked into a lock its partner's command could not undo
        released = memory[MEMORY.lost + i] and t_s - memory[MEMORY.lost_t + i] < LOST_RELEASE_S
        blind = t_s < memory[MEMORY.blind_until] and (int(memory[MEMORY.blind_wheels]) >> i) & 1
        out[OUT.cap + i] = 0.0 if i == probe or released or blind else math.inf
        out[OUT.omega + i] = omega[i] * memory[MEMORY.radius + i]
    out[OUT.wheel_faults] = faults
    out[OUT.inertial_fault] = memory[MEMORY.inertial_fault]
    out[OUT.decel_seen] = memory[MEMORY.decel_seen]
    out[OUT.suspect] = suspect


class VehicleEstimator:
    """The estimator of one controller: ``update`` once per control period."""

    def __init__(self, config: ControllerConfig) -> None:
        c, n = config, config.nominal
        j, r_eff = c.wheel_inertia_kgm2, c.r_eff_m
        self.truth_inputs = c.truth_inputs
        self._run_start_seen = True  # offline, every run is seen from its start
        self._params = pack(
            EstimatorParams,
            period=c.control_period_s,
            r_eff=r_eff,
            wheel_inertia=j,
            mass=n.mass_kg,
            cg_height=n.cg_height_m,
            lf=n.lf_m,
            lr=n.lr_m,
            tw=n.tw_m,
            roll_share_front=n.roll_share_front,
            # the sensor's own lag comes first: together they make about the body's lag
            load_lag=max(n.load_transfer_tau_s - n.accel_filter_lag_s, c.control_period_s),
            drag=0.5 * n.air_density_kgm3 * n.drag_area_m2,
            accel_lag=n.accel_filter_lag_s,
            accel_noise=n.accel_noise_mps2,
            offset_walk=0.02,
            offset_prior=0.1,  # how steady the cruise before the stop was
            wheel_noise=0.003,
            probe_sigma=0.010,
            probe_gap=0.05,
            probe_max=0.06,
            probe_min_speed=10.0 * KMH,
            noisy_jumps=3.0,
            zero_confirm=0.15,
            stuck_time=0.05,
            check_speed=10.0 * KMH,
            pitch=2.0 * math.pi / n.tone_wheel_teeth,
            virtual_threshold=1.5,
            virtual_confirm=0.2,
        )
        self.reset()

    @property
    def run_start_seen(self) -> bool:
        """Whether the ECU saw the stop begin (a node that started mid-stop did not): it
        decides how the estimator starts if the first cycle is not a cruise."""
        return self._run_start_seen

    @run_start_seen.setter
    def run_start_seen(self, seen: bool) -> None:
        self._run_start_seen = seen
        self._memory[MEMORY.run_start_seen] = float(seen)

    def reset(self) -> None:
        self._memory = np.zeros(size(EstimatorMemory))
        self._memory[MEMORY.run_start_seen] = float(self._run_start_seen)
        self._out = np.zeros(size(EstimateOut))
        self._caps: tuple[float, ...] = (math.inf,) * 4

    def update(
        self, m: Measurement, torque_prev: tuple[float, ...], bypassed: bool = False, releasable: int = ALL_WHEELS
    ) -> VehicleEstimate:
        """This cycle's estimate (or, with truth inputs, the truth; monitored all the same);
        ``torque_prev`` is what braked the wheels over the last period, ``bypassed`` whether
        the driver, not the controller, brakes (the modulator's failsafe), ``releasable``
        which wheels' brakes the actuator could empty now (bit i: wheel i)."""
        estimate_vehicle(
            self._memory,
            self._out,
            m.t,
            m.omega,
            m.accel[0],
            m.accel[1],
            m.yaw_rate,
            torque_prev,
            m.driver_torque,
            m.held,
            bypassed,
            releasable,
            self._params,
        )
        o = self._out.tolist()  # one conversion: indexing the array costs more
        self._caps = (math.inf,) * 4 if self.truth_inputs else tuple(o[OUT.cap : OUT.cap + 4])
        omega = tuple(o[OUT.omega : OUT.omega + 4])
        if self.truth_inputs and m.truth is not None:  # today's bench: truth in, no sensor monitoring
            t = m.truth
            return VehicleEstimate(t.v_ref, t.a_ref, t.fz, omega, TRUTH_INPUTS)  # type: ignore[arg-type]
        faults, inertial = int(o[OUT.wheel_faults]), o[OUT.inertial_fault] != 0.0
        return VehicleEstimate(
            o[OUT.v],
            o[OUT.a],
            tuple(o[OUT.fz : OUT.fz + 4]),  # type: ignore[arg-type]
            omega,  # type: ignore[arg-type]
            WHEELS_ONLY if inertial else ESTIMATED,
            faults,
            inertial,
            faults & (faults - 1) != 0,  # more than one bit: more than one sensor lost
            o[OUT.decel_seen],
            int(o[OUT.suspect]),
        )

    @property
    def caps(self) -> tuple[float, ...]:
        """Per wheel, the torque cap of this cycle [N m]: 0 on a probed wheel (no probes with
        truth inputs, which need no speed measurement)."""
        return self._caps

    def wheel_fault_kinds(self) -> tuple[str | None, ...]:
        """Why each lost wheel sensor was found implausible (None: not lost), by the check that
        tripped in ``monitor_wheels``: "erratic" (spikes), "signal_lost" (0 while released and
        the car moves) or "stuck" (a frozen reading). A lost sensor's counts stay as they tripped."""
        mem, params = self._memory, self._params
        kinds: list[str | None] = []
        for i in range(4):
            if not mem[MEMORY.lost + i]:
                kinds.append(None)
            elif mem[MEMORY.jumps + i] >= params[PARAMS.noisy_jumps]:
                kinds.append("erratic")
            elif mem[MEMORY.zero_t + i] > params[PARAMS.zero_confirm]:
                kinds.append("signal_lost")
            else:
                kinds.append("stuck")
        return tuple(kinds)

    def diagnostics(self) -> dict | None:
        """Probes and when each fault was found, for the summaries (None with truth inputs,
        which run without the sensor monitoring)."""
        if self.truth_inputs:
            return None
        mem = self._memory
        lost_t = [None if math.isnan(x) else round(float(x), 4) for x in mem[MEMORY.lost_t : MEMORY.lost_t + 4]]
        inertial_t = mem[MEMORY.inertial_fault_t]
        return {
            "probes": int(mem[MEMORY.probes]),
            "wheel_readings": int(mem[MEMORY.wheel_readings]),
            "wheel_sensor_lost_at_s": lost_t,
            "inertial_fault_at_s": None
            if math.isnan(inertial_t) or not mem[MEMORY.started]
            else round(float(inertial_t), 4),
        }
