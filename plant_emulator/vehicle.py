"""Vehicle dynamics: longitudinal, lateral and yaw motion of the body plus four wheel
rotations (eq. 3-16), load transfer, rolling resistance and aerodynamic drag.

Wheels are indexed FL, FR, RL, RR (the paper's 1-4, k in eq. 36). The body frame has x
forward and y to the left; yaw rate ``r`` is positive counter-clockwise, so the left
wheels sit at y = +t_w (eq. 8-11). Everything here is a pure function of state and
parameters; clocks, buses and files live elsewhere.

Numerics: as speed falls the slip dynamics stiffen (time constant proportional to v,
about 0.1 ms at 1 km/h), so each wheel is advanced linearised
on its own (an exponential Euler step, stable at any step); the body takes the tire
force that balances the wheel's impulse, and is advanced explicitly (semi-implicit Euler).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from abs_hil.core.compiled import compiled
from abs_hil.core.loads import GRAVITY, transferred_wheel_loads
from abs_hil.core.slip import slip_scale, wheel_slip
from abs_hil.core.tire import pacejka_coefficients, reference_slip_eq38, tire_force_x_and_slope, tire_force_y

WHEELS = ("FL", "FR", "RL", "RR")


class VehicleParams(NamedTuple):
    """Vehicle parameters: Table 2 of the paper, plus stated values the paper omits. A tuple
    of floats, so that the compiled physics takes it as it is."""

    mass_kg: float = 1100.0  # Table 2
    wheel_inertia_kgm2: float = 0.6  # Table 2, J_w
    r_eff_m: float = 0.353  # Table 2, effective rolling radius
    lf_m: float = 1.165  # Table 2, front axle to CG
    lr_m: float = 1.165  # Table 2, rear axle to CG
    tw_m: float = 0.740  # Table 2, half track width
    cg_height_m: float = 0.55  # not in the paper: a typical sedan CG height
    yaw_inertia_kgm2: float = 1500.0  # not in the paper: about m * lf * lr
    rolling_resistance: float = 0.012  # not in the paper: c_rr of a passenger tire
    drag_area_m2: float = 0.66  # not in the paper: Cd 0.30 x frontal area 2.2 m^2
    air_density_kgm3: float = 1.2
    load_transfer_tau_s: float = 0.05  # not in the paper: pitch/roll settling as a lag
    roll_share_front: float = 0.55  # front axle's share of lateral load transfer
    fz_min_n: float = 50.0  # a wheel's load never drops below this (no wheel lift)

    @property
    def wheelbase_m(self) -> float:
        return self.lf_m + self.lr_m


class VehicleState(NamedTuple):
    """Plant state. Position in the road frame; velocities in the body frame."""

    t: float  # s
    x: float  # m, travelled along the road's x axis
    y: float  # m
    psi: float  # rad, heading
    vx: float  # m/s
    vy: float  # m/s
    r: float  # rad/s, yaw rate
    omega: tuple[float, float, float, float]  # rad/s, wheel speeds
    ax_lt: float  # m/s^2, longitudinal acceleration seen by load transfer (lagged)
    ay_lt: float  # m/s^2, lateral acceleration seen by load transfer (lagged)
    ax: float  # m/s^2, longitudinal specific force of the last step: (tire forces + drag) / m
    path: float  # m, path length travelled by the CG
    ay: float = 0.0  # m/s^2, lateral specific force of the last step


@compiled
def wheel_position(params: VehicleParams, i: int) -> tuple[float, float]:
    """(x, y) of wheel i (FL, FR, RL, RR) relative to the CG [m]."""
    return (params.lf_m if i < 2 else -params.lr_m), (params.tw_m if i % 2 == 0 else -params.tw_m)


def initial_state(params: VehicleParams, v0_mps: float, grade: float = 0.0) -> VehicleState:
    """Straight-ahead cruising at v0 with free-rolling wheels and settled loads: on a grade
    the drive holds the speed, so the specific force is the slope's g sin(theta)."""
    v0 = float(v0_mps)
    w = v0 / params.r_eff_m
    f = GRAVITY * math.sin(grade_angle(grade))
    return VehicleState(0.0, 0.0, 0.0, 0.0, v0, 0.0, 0.0, (w, w, w, w), f, 0.0, f, 0.0, 0.0)


@compiled
def grade_angle(grade: float) -> float:
    """The road's inclination [rad] from its grade (rise over run, 0.08 = 8 % uphill)."""
    return math.atan(grade)


@compiled
def wheel_loads(
    params: VehicleParams, ax_mps2: float, ay_mps2: float, grade: float = 0.0
) -> tuple[float, float, float, float]:
    """Fz of FL, FR, RL, RR [N]: the static split of the weight's normal part (g cos theta on a
    grade) plus longitudinal and lateral load transfer. The accelerations are specific forces
    (tire forces and drag over the mass): on a grade the weight's slope component acts at the
    CG just as an acceleration does, so they are what transfers load."""
    g_normal = GRAVITY * math.cos(grade_angle(grade))
    return transferred_wheel_loads(
        params.mass_kg,
        params.cg_height_m,
        params.lf_m,
        params.lr_m,
        params.tw_m,
        params.roll_share_front,
        params.fz_min_n,
        g_normal,
        ax_mps2,
        ay_mps2,
    )


@compiled
def planar_speed(vx: float, vy: float) -> float:
    """The length of a velocity (vx, vy) [m/s], as sqrt(vx^2 + vy^2): the same to the bit
    compiled and in plain Python (CPython's math.hypot rounds otherwise than C's)."""
    return math.sqrt(vx * vx + vy * vy)


@compiled
def corner_kinematics(
    vx: float, vy: float, r: float, x_i: float, y_i: float, steer_rad: float, r_eff_m: float
) -> tuple[float, float]:
    """Slip angle alpha_i [rad] and the vehicle speed at the wheel as an angular speed
    omega_v,i [rad/s] of the wheel at (x_i, y_i) (eq. 7-16).

    The wheel centre moves at (vx - r y_i, vy + r x_i) (eq. 8-11) in the direction xi_i
    (eq. 13-16); alpha_i = delta_i - xi_i (eq. 12); omega_v,i = V_t,i cos(alpha_i) / r_eff (eq. 7).
    """
    vxi, vyi = vx - r * y_i, vy + r * x_i
    alpha = steer_rad - math.atan2(vyi, vxi)
    return alpha, planar_speed(vxi, vyi) * math.cos(alpha) / r_eff_m


@compiled
def lateral_slip_angle(alpha: float) -> float:
    """The slip angle the lateral force sees [rad], within +-90 deg: a wheel travelling
    backwards at alpha is, to its tyre, one travelling forwards with its lateral velocity,
    so the force keeps opposing the sideways motion."""
    cos_alpha = math.cos(alpha)
    return alpha if cos_alpha >= 0.0 else math.atan2(math.sin(alpha), -cos_alpha)


@compiled
def aero_drag(params: VehicleParams, vx: float) -> float:
    """Aerodynamic drag force along x [N], opposing the motion."""
    return -0.5 * params.air_density_kgm3 * params.drag_area_m2 * vx * abs(vx)


@compiled
def rolling_resistance_torque(params: VehicleParams, fz_n: float, omega: float) -> float:
    """Rolling resistance moment on a wheel [N m], part of Delta_i in eq. 3-6; zero when locked."""
    return params.rolling_resistance * fz_n * params.r_eff_m if omega > 0.0 else 0.0


@compiled
def corner_step(
    params: VehicleParams,
    i: int,
    vx: float,
    vy: float,
    r: float,
    omega: float,
    fz: float,
    brake_torque: float,
    mu: float,
    steer_rad: float,
    h: float,
) -> tuple[float, float, float, float]:
    """Wheel i over h [s]: its new speed [rad/s], and the force (Fx, Fy) [N] and yaw moment
    Mz [N m] it puts on the body (eq. 3-6, 8-16).

    Eq. 3-6, J dw/dt = -T_b - r_eff Fx - T_rr, is taken as one exponential Euler step
    linearised in w on the stable branch (exact for a linear tire under a torque step,
    L-stable); the body gets the force that balances the wheel's impulse.
    """
    j, r_eff = params.wheel_inertia_kgm2, params.r_eff_m
    xi, yi = wheel_position(params, i)
    steer = steer_rad if i < 2 else 0.0
    alpha, wv = corner_kinematics(vx, vy, r, xi, yi, steer, r_eff)
    coeffs = pacejka_coefficients(fz)
    fx, dfx = tire_force_x_and_slope(wheel_slip(omega, wv), coeffs, mu)
    tb_rr = brake_torque + rolling_resistance_torque(params, fz, omega)
    accel = (-tb_rr - r_eff * fx) / j
    z = -h * r_eff * dfx / (j * slip_scale(wv))  # h * d(accel)/dw, used only where it damps (z < 0)
    w_new = omega + h * accel * (math.expm1(z) / z if z < -1e-9 else 1.0)
    if w_new < 0.0:
        w_new = 0.0  # locked: the brake's static friction holds the wheel
        fx_eff = fx
    else:
        fx_eff = -(tb_rr + j * (w_new - omega) / h) / r_eff  # the impulse the wheel took from the road
    fy = tire_force_y(lateral_slip_angle(alpha), fz, coeffs, mu, fx_eff)
    cs, sn = math.cos(steer), math.sin(steer)
    fxi, fyi = fx_eff * cs - fy * sn, fx_eff * sn + fy * cs
    return w_new, fxi, fyi, xi * fyi - yi * fxi


@compiled
def step(
    state: VehicleState,
    params: VehicleParams,
    brake_torque: tuple[float, float, float, float],
    mu: tuple[float, float, float, float],
    grade: float,
    steer_rad: float,
    h: float,
) -> VehicleState:
    """Advance the plant by h [s] under applied brake torques [N m] (>= 0), road mu per
    wheel, road grade (rise over run) and front steering angle. Rear-wheel drive with the
    clutch open while braking: T_e = 0 in eq. 5-6. The weight's slope component
    g sin(theta) decelerates the body uphill and accelerates it downhill.
    """
    t, x, y, psi, vx, vy, r, omegas, ax_lt, ay_lt, _, path, _ = state
    fzs = wheel_loads(params, ax_lt, ay_lt, grade)
    fx_body = fy_body = mz = 0.0
    new_omega = np.empty(4)
    for i in range(4):
        w, fxi, fyi, mzi = corner_step(params, i, vx, vy, r, omegas[i], fzs[i], brake_torque[i], mu[i], steer_rad, h)
        new_omega[i] = w
        fx_body += fxi
        fy_body += fyi
        mz += mzi
    m = params.mass_kg
    ax = (fx_body + aero_drag(params, vx)) / m
    ay = fy_body / m
    vx_new = vx + h * (ax - GRAVITY * math.sin(grade_angle(grade)) + r * vy)
    vy_new = vy + h * (ay - r * vx)
    r_new = r + h * mz / params.yaw_inertia_kgm2
    psi_new = psi + h * r_new
    # Position by the trapezoid of the old and new velocity (second order, like the wheels).
    c0, s0, c1, s1 = math.cos(psi), math.sin(psi), math.cos(psi_new), math.sin(psi_new)
    decay = math.exp(-h / params.load_transfer_tau_s)
    return VehicleState(
        t + h,
        x + 0.5 * h * (vx * c0 - vy * s0 + vx_new * c1 - vy_new * s1),
        y + 0.5 * h * (vx * s0 + vy * c0 + vx_new * s1 + vy_new * c1),
        psi_new,
        vx_new,
        vy_new,
        r_new,
        (new_omega[0], new_omega[1], new_omega[2], new_omega[3]),
        ax + (ax_lt - ax) * decay,
        ay + (ay_lt - ay) * decay,
        ax,
        path + 0.5 * h * (planar_speed(vx, vy) + planar_speed(vx_new, vy_new)),
        ay,
    )


@compiled
def slip_of(state: VehicleState, params: VehicleParams, i: int, steer_rad: float) -> float:
    """Wheel i's slip (eq. 7) at the given state."""
    xi, yi = wheel_position(params, i)
    _, wv = corner_kinematics(state.vx, state.vy, state.r, xi, yi, steer_rad if i < 2 else 0.0, params.r_eff_m)
    return wheel_slip(state.omega[i], wv)


@compiled
def slips(state: VehicleState, params: VehicleParams, steer_rad: float = 0.0) -> tuple[float, float, float, float]:
    """The four wheels' slip (eq. 7) at the given state."""
    return (
        slip_of(state, params, 0, steer_rad),
        slip_of(state, params, 1, steer_rad),
        slip_of(state, params, 2, steer_rad),
        slip_of(state, params, 3, steer_rad),
    )


# --- the hot path: the state as a flat vector, stepped in place by one compiled call --------
# (a NamedTuple argument costs microseconds to pass into compiled code; an array does not)

#: VehicleState's fields in order, omega spread over four entries.
STATE_VECTOR_SIZE = 16


def state_vector(state: VehicleState) -> np.ndarray:
    """The state as a float vector (t, x, y, psi, vx, vy, r, omega x 4, ax_lt, ay_lt, ax, path, ay)."""
    return np.array([*state[:7], *state.omega, *state[8:]], dtype=float)


@compiled
def state_from_vector(v: np.ndarray) -> VehicleState:
    """The VehicleState a state vector holds."""
    return VehicleState(
        v[0], v[1], v[2], v[3], v[4], v[5], v[6], (v[7], v[8], v[9], v[10]), v[11], v[12], v[13], v[14], v[15]
    )


@compiled
def params_from_vector(p: np.ndarray) -> VehicleParams:
    """The VehicleParams a float vector of its fields (in order) holds."""
    return VehicleParams(p[0], p[1], p[2], p[3], p[4], p[5], p[6], p[7], p[8], p[9], p[10], p[11], p[12], p[13])


@compiled
def step_vector(
    v: np.ndarray,
    p: np.ndarray,
    brake_torque: tuple[float, float, float, float],
    mu: tuple[float, float, float, float],
    grade: float,
    steer_rad: float,
    h: float,
) -> None:
    """``step`` on a state vector, in place, with the parameters as a vector."""
    s = step(state_from_vector(v), params_from_vector(p), brake_torque, mu, grade, steer_rad, h)
    v[0], v[1], v[2], v[3], v[4], v[5], v[6] = s.t, s.x, s.y, s.psi, s.vx, s.vy, s.r
    v[7], v[8], v[9], v[10] = s.omega
    v[11], v[12], v[13], v[14], v[15] = s.ax_lt, s.ay_lt, s.ax, s.path, s.ay


@compiled
def observe_vector(v: np.ndarray, p: np.ndarray, steer_rad: float, grade: float) -> tuple[float, ...]:
    """What the plant shows at a state vector: Fz [N], slip (eq. 7) and the reference slip
    -lambda*(Fz) (eq. 38) of the four wheels, as one flat 12-tuple."""
    s, params = state_from_vector(v), params_from_vector(p)
    f0, f1, f2, f3 = wheel_loads(params, s.ax_lt, s.ay_lt, grade)
    s0, s1, s2, s3 = slips(s, params, steer_rad)
    return (
        f0,
        f1,
        f2,
        f3,
        s0,
        s1,
        s2,
        s3,
        -reference_slip_eq38(f0),
        -reference_slip_eq38(f1),
        -reference_slip_eq38(f2),
        -reference_slip_eq38(f3),
    )
