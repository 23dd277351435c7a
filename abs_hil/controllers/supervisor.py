"""The safety supervisor every controller runs inside: never worse than the driver alone.

An ABS may take braking away from the driver only to keep a wheel from locking. The
supervisor sits between the control law and the actuator, knows only what the ECU knows
(the wheel speeds, the inertial sensor, the driver's demand, the estimate) and judges the
law's command each cycle against that rule, whatever the law is:

- **Give-back** (per wheel, torque commands): a wheel held below the driver's demand while
  neither it nor its axle partner is near locking (slip under ``GIVE_BACK_SLIP``; a wheel
  held below its demand because its partner is, by select-low or the yaw moment limitation
  on split mu, is held for the car's stability) for longer than ``GIVE_BACK_S`` is
  given its braking back, the torque ramped towards the demand at ``GIVE_BACK_RATE_NM_PER_S``,
  and held at it until the wheel slips beyond ``GIVE_BACK_END_SLIP`` (it is near its peak:
  the law has it again). A wheel given back ``GIVE_BACK_LIMIT`` times in one stop says the
  law itself keeps braking rolling wheels below the demand: base braking.
- **No deceleration** (the whole car): the driver brakes, the law takes braking away, the car
  moves, and for ``NO_DECEL_S`` neither the accelerometer (while it is believed) nor the
  fastest wheel shows ``NO_DECEL_MPS2`` of deceleration: the brakes go back to the driver
  (base braking, the lamp on) for the rest of the stop.
- **Implausible speed estimate**: for ``IMPLAUSIBLE_S`` every wheel rolls more than
  ``IMPLAUSIBLE_SHARE`` below the speed the estimate believes while the law takes braking
  away, and the estimate has fallen by ``IMPLAUSIBLE_DROP_MPS`` less than the accelerometer
  says the car slowed (or the accelerometer is not believed): the estimate is what releases
  the brakes, and neither the wheels nor the inertial sensor confirm it. Base braking too.
  (Deep slip under a right estimate, a law that fails to release, is the locked wheels'
  braking, no worse than the driver's, and not this check's.)

A valve command (apply / hold / dump) is judged by the two car-level checks; its give-back
would have to re-sync the law's own pressure model and is not made (docs/estimation.md).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from abs_hil.core.compiled import compiled
from abs_hil.core.layout import offsets, size

#: A wheel slipping less than this is not near locking: every shipped tyre's peak lies at
#: 8-20 % slip, and at 3 % a tyre gives at most about half of its peak force.
GIVE_BACK_SLIP = 0.03
#: Held below the demand and not near locking this long [s]: longer than a probe (60 ms),
#: a blind start (0.2 s) and the release of a wheel whose sensor was just lost (60 ms).
GIVE_BACK_S = 0.25
#: The torque given back rises at this rate [N m/s]: a front wheel's full demand (2500 N m)
#: in half a second, slow enough that the law sees the wheel reach its peak.
GIVE_BACK_RATE_NM_PER_S = 5000.0
#: A wheel given back its braking returns to the law once it slips this much.
GIVE_BACK_END_SLIP = 0.05
#: A wheel given back this often in one stop: the law is broken, the brakes the driver's.
#: A sound law's wheel regains its slip within ``GIVE_BACK_S`` of a release (a mu jump
#: from low to high, a probe), so even one give-back is rare; three leave no doubt.
GIVE_BACK_LIMIT = 3
#: Less deceleration than this [m/s^2] is none: the lowest road the product ships (mu 0.15)
#: brakes at 1.5 m/s^2, and the accelerometer reads the road's forces, not the grade's.
NO_DECEL_MPS2 = 1.0
#: ... for this long [s]: longer than any ABS cycle and an actuator's build-up from zero.
NO_DECEL_S = 0.5
#: The checks judge a moving car only: its fastest wheel above this [m/s].
MIN_SPEED_MPS = 3.0
#: The law takes braking away when its total is below the driver's by more than this [N m].
TAKING_MARGIN_NM = 50.0
#: Every wheel this share below the estimate ...
IMPLAUSIBLE_SHARE = 0.3
#: ... for this long [s] ...
IMPLAUSIBLE_S = 0.5
#: ... while the estimate fell by this much less than the accelerometer's reading says the
#: car slowed [m/s] (a 10 % grade shifts that reading by 1 m/s^2, 0.5 m/s over the window).
IMPLAUSIBLE_DROP_MPS = 1.0
#: Why the supervisor handed the brakes to the driver (``reason`` codes).
REASONS = (
    None,
    "no deceleration while the driver brakes",
    "speed estimate implausible against every wheel",
    "the law keeps braking rolling wheels below the driver's demand",
)


class SupervisorParams(NamedTuple):
    """Its parameter vector (slot widths; see core/layout.py)."""

    period: int = 1  # the control period [s]
    r_eff: int = 1  # nominal rolling radius [m]
    torque_output: int = 1  # 1: the command is a torque (give-back applies)


class SupervisorMemory(NamedTuple):
    """Its state (slot widths)."""

    below_t: int = 4  # per wheel: held below the demand, not near locking, this long [s]
    giving: int = 4  # per wheel: 1 while its braking is given back
    given_nm: int = 4  # per wheel: the torque given back so far [N m]
    give_backs: int = 1  # give-backs started
    wheel_give_backs: int = 4  # per wheel
    given_s: int = 1  # wheel-seconds of give-back
    window_t: int = 1  # the no-deceleration window so far [s]
    window_v: int = 1  # the fastest wheel's speed at its start [m/s]
    window_f: int = 1  # the accelerometer's reading summed over it [m/s^2 per cycle]
    implausible_t: int = 1  # every wheel far below the estimate this long [s]
    implausible_v: int = 1  # the estimate when that began [m/s]
    implausible_dv: int = 1  # the speed the accelerometer says the car lost since [m/s]
    reason: int = 1  # 0: the law commands; else base braking since ``tripped_t`` (REASONS)
    tripped_t: int = 1  # [s]


PARAMS, MEMORY = offsets(SupervisorParams), offsets(SupervisorMemory)


@compiled
def supervise(
    memory: np.ndarray,
    torque: np.ndarray,
    t_s: float,
    omega: tuple,
    accel_x: float,
    inertial_ok: bool,
    v_est: float,
    driver: tuple,
    params: np.ndarray,
) -> bool:
    """Judge this cycle's command ``torque`` (in place) against the driver's demand; True if
    the brakes are the driver's (base braking) from now on."""
    if memory[MEMORY.reason] != 0.0:
        return True
    ts, r_eff = params[PARAMS.period], params[PARAMS.r_eff]
    fastest = 0.0
    demand = commanded = 0.0
    for i in range(4):
        fastest = max(fastest, omega[i] * r_eff)
        demand += driver[i]
        commanded += torque[i]
    moving = fastest > MIN_SPEED_MPS
    taking = moving and commanded < demand - TAKING_MARGIN_NM
    # the car: no deceleration while the law takes braking away
    if taking:
        if memory[MEMORY.window_t] == 0.0:
            memory[MEMORY.window_v], memory[MEMORY.window_f] = fastest, 0.0
        memory[MEMORY.window_t] += ts
        memory[MEMORY.window_f] += accel_x if inertial_ok else 0.0
        if memory[MEMORY.window_t] >= NO_DECEL_S - 1e-9:
            n = memory[MEMORY.window_t] / ts
            wheels_decel = (memory[MEMORY.window_v] - fastest) / memory[MEMORY.window_t]
            accel_decel = -memory[MEMORY.window_f] / n if inertial_ok else 0.0
            if wheels_decel < NO_DECEL_MPS2 and accel_decel < NO_DECEL_MPS2:
                memory[MEMORY.reason], memory[MEMORY.tripped_t] = 1.0, t_s
                return True
            memory[MEMORY.window_t] = 0.0
    else:
        memory[MEMORY.window_t] = 0.0
    # the estimate: far above every wheel while the law releases
    if taking and fastest < (1.0 - IMPLAUSIBLE_SHARE) * v_est:
        if memory[MEMORY.implausible_t] == 0.0:
            memory[MEMORY.implausible_v], memory[MEMORY.implausible_dv] = v_est, 0.0
        memory[MEMORY.implausible_t] += ts
        memory[MEMORY.implausible_dv] -= accel_x * ts
        if memory[MEMORY.implausible_t] >= IMPLAUSIBLE_S - 1e-9:
            fell = memory[MEMORY.implausible_v] - v_est
            if not inertial_ok or fell < memory[MEMORY.implausible_dv] - IMPLAUSIBLE_DROP_MPS:
                memory[MEMORY.reason], memory[MEMORY.tripped_t] = 2.0, t_s
                return True
            memory[MEMORY.implausible_t] = 0.0  # the accelerometer vouches for it: judge anew
    else:
        memory[MEMORY.implausible_t] = 0.0
    if params[PARAMS.torque_output] == 0.0:
        return False
    # each wheel: braking held back from an axle whose wheels are not near locking is given back
    slips = np.empty(4)
    for i in range(4):
        slips[i] = 1.0 - omega[i] * r_eff / v_est if v_est > 0.0 else 0.0
    for i in range(4):
        slip = slips[i]
        below = torque[i] < driver[i] - TAKING_MARGIN_NM / 4.0
        if memory[MEMORY.giving + i] != 0.0:
            if slip > GIVE_BACK_END_SLIP or not moving:
                memory[MEMORY.giving + i] = 0.0
                memory[MEMORY.below_t + i] = 0.0
            else:
                memory[MEMORY.given_nm + i] = min(memory[MEMORY.given_nm + i] + GIVE_BACK_RATE_NM_PER_S * ts, driver[i])
                torque[i] = max(torque[i], memory[MEMORY.given_nm + i])
                memory[MEMORY.given_s] += ts
            continue
        if moving and below and max(slip, slips[i ^ 1]) < GIVE_BACK_SLIP:
            memory[MEMORY.below_t + i] += ts
        else:
            memory[MEMORY.below_t + i] = 0.0
        if memory[MEMORY.below_t + i] > GIVE_BACK_S:
            if memory[MEMORY.wheel_give_backs + i] >= GIVE_BACK_LIMIT:
                memory[MEMORY.reason], memory[MEMORY.tripped_t] = 3.0, t_s
                return True
            memory[MEMORY.wheel_give_backs + i] += 1.0
            memory[MEMORY.giving + i] = 1.0
            memory[MEMORY.given_nm + i] = torque[i] + GIVE_BACK_RATE_NM_PER_S * ts
            torque[i] = min(memory[MEMORY.given_nm + i], driver[i])
            memory[MEMORY.give_backs] += 1.0
            memory[MEMORY.given_s] += ts
    return False


class Supervisor:
    """One controller's supervisor: ``check`` once per cycle on the law's command."""

    def __init__(self, control_period_s: float, r_eff_m: float, torque_output: bool) -> None:
        self._params = np.array((control_period_s, r_eff_m, float(torque_output)))
        self._torque = np.zeros(4)  # the command judged, in place (a law may answer in integers)
        self.reset()

    def reset(self) -> None:
        """A new stop: nothing given back, the law in charge."""
        self._memory = np.zeros(size(SupervisorMemory))

    def check(
        self, t_s: float, omega: tuple, accel_x: float, inertial_ok: bool, v_est: float, driver: tuple, torque: tuple
    ) -> tuple[tuple[float, ...] | None, bool]:
        """The torque to command instead of the law's (None: the law's stands) and whether
        the brakes are the driver's from now on."""
        out = self._torque
        out[:] = torque
        base = supervise(self._memory, out, t_s, omega, accel_x, inertial_ok, v_est, driver, self._params)
        given = out.tolist()
        return (tuple(given) if not base and given != list(torque) else None), base

    @property
    def base_braking(self) -> bool:
        return self._memory[MEMORY.reason] != 0.0

    def summary(self) -> dict:
        """Every intervention of this stop, for the summaries."""
        mem = self._memory
        reason = int(mem[MEMORY.reason])
        return {
            "give_backs": int(mem[MEMORY.give_backs]),
            "given_back_wheel_s": round(float(mem[MEMORY.given_s]), 4),
            "base_braking_at_s": round(float(mem[MEMORY.tripped_t]), 4) if reason else None,
            "reason": REASONS[reason],
        }
