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
from dataclasses import dataclass
from functools import cached_property
from typing import NamedTuple

from plant_emulator.tire import pacejka_coefficients, tire_force_x_and_slope, tire_force_y

GRAVITY = 9.81
WHEELS = ("FL", "FR", "RL", "RR")


@dataclass(frozen=True)
class VehicleParams:
    """Vehicle parameters: Table 2 of the paper, plus stated values the paper omits."""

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

    @cached_property
    def wheel_positions(self) -> tuple[tuple[float, float], ...]:
        """(x, y) of FL, FR, RL, RR relative to the CG [m]."""
        return ((self.lf_m, self.tw_m), (self.lf_m, -self.tw_m), (-self.lr_m, self.tw_m), (-self.lr_m, -self.tw_m))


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
    ax: float  # m/s^2, longitudinal body acceleration of the last step
    path: float  # m, path length travelled by the CG


def initial_state(params: VehicleParams, v0_mps: float) -> VehicleState:
    """Straight-ahead driving at v0 with free-rolling wheels and static loads."""
    w = v0_mps / params.r_eff_m
    return VehicleState(0.0, 0.0, 0.0, 0.0, v0_mps, 0.0, 0.0, (w, w, w, w), 0.0, 0.0, 0.0, 0.0)


def wheel_loads(params: VehicleParams, ax_mps2: float, ay_mps2: float) -> tuple[float, ...]:
    """Fz of FL, FR, RL, RR [N]: static split plus longitudinal and lateral load transfer."""
    m, h, ell = params.mass_kg, params.cg_height_m, params.wheelbase_m
    front = m * (GRAVITY * params.lr_m - ax_mps2 * h) / (2.0 * ell)
    rear = m * (GRAVITY * params.lf_m + ax_mps2 * h) / (2.0 * ell)
    lateral = m * ay_mps2 * h / (2.0 * params.tw_m)
    df, dr = lateral * params.roll_share_front, lateral * (1.0 - params.roll_share_front)
    lo = params.fz_min_n
    fz = (front - df, front + df, rear - dr, rear + dr)
    return fz if min(fz) >= lo else tuple(f if f > lo else lo for f in fz)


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
    return alpha, math.hypot(vxi, vyi) * math.cos(alpha) / r_eff_m


def wheel_slip(omega: float, omega_v_: float) -> float:
    """Longitudinal slip (omega - omega_v) / omega_v (eq. 1, 7; SPEC-NOTES sign)."""
    return (omega - omega_v_) / omega_v_


def aero_drag(params: VehicleParams, vx: float) -> float:
    """Aerodynamic drag force along x [N], opposing the motion."""
    return -0.5 * params.air_density_kgm3 * params.drag_area_m2 * vx * abs(vx)


def rolling_resistance_torque(params: VehicleParams, fz_n: float, omega: float) -> float:
    """Rolling resistance moment on a wheel [N m], part of Delta_i in eq. 3-6; zero when locked."""
    return params.rolling_resistance * fz_n * params.r_eff_m if omega > 0.0 else 0.0


def step(
    state: VehicleState,
    params: VehicleParams,
    brake_torque: tuple[float, ...],
    mu: tuple[float, ...],
    steer_rad: float,
    h: float,
) -> VehicleState:
    """Advance the plant by h [s] under applied brake torques [N m] (>= 0), road mu per
    wheel and front steering angle. Rear-wheel drive with the clutch open while braking:
    T_e = 0 in eq. 5-6.
    """
    t, x, y, psi, vx, vy, r, omegas, ax_lt, ay_lt, _, path = state
    j, r_eff = params.wheel_inertia_kgm2, params.r_eff_m
    fzs = wheel_loads(params, ax_lt, ay_lt)
    front_cos, front_sin = math.cos(steer_rad), math.sin(steer_rad)
    fx_body = fy_body = mz = 0.0
    new_omega = []
    for i, (xi, yi) in enumerate(params.wheel_positions):
        steer, cs, sn = (steer_rad, front_cos, front_sin) if i < 2 else (0.0, 1.0, 0.0)
        alpha, wv = corner_kinematics(vx, vy, r, xi, yi, steer, r_eff)
        fz, w = fzs[i], omegas[i]
        coeffs = pacejka_coefficients(fz)
        fx, dfx = tire_force_x_and_slope(wheel_slip(w, wv), coeffs, mu[i])
        # Eq. 3-6: J dw/dt = -T_b - r_eff Fx - T_rr, one exponential Euler step linearised in
        # w on the stable branch (exact for a linear tire under a torque step, L-stable).
        tb_rr = brake_torque[i] + rolling_resistance_torque(params, fz, w)
        accel = (-tb_rr - r_eff * fx) / j
        z = -h * r_eff * dfx / (j * wv)  # h * d(accel)/dw, used only where it damps (z < 0)
        w_new = w + h * accel * (math.expm1(z) / z if z < -1e-9 else 1.0)
        if w_new < 0.0:
            w_new = 0.0  # locked: the brake's static friction holds the wheel
            fx_eff = fx
        else:
            fx_eff = -(tb_rr + j * (w_new - w) / h) / r_eff  # the impulse the wheel took from the road
        fy = tire_force_y(alpha, fz, coeffs, mu[i], fx_eff)
        fxi, fyi = fx_eff * cs - fy * sn, fx_eff * sn + fy * cs
        fx_body += fxi
        fy_body += fyi
        mz += xi * fyi - yi * fxi
        new_omega.append(w_new)
    m = params.mass_kg
    ax = (fx_body + aero_drag(params, vx)) / m
    ay = fy_body / m
    vx_new = vx + h * (ax + r * vy)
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
        tuple(new_omega),
        ax + (ax_lt - ax) * decay,
        ay + (ay_lt - ay) * decay,
        ax,
        path + 0.5 * h * (math.hypot(vx, vy) + math.hypot(vx_new, vy_new)),
    )


def slips(state: VehicleState, params: VehicleParams, steer_rad: float = 0.0) -> tuple[float, ...]:
    """The four wheels' slip (eq. 7) at the given state."""
    out = []
    for i, (xi, yi) in enumerate(params.wheel_positions):
        _, wv = corner_kinematics(state.vx, state.vy, state.r, xi, yi, steer_rad if i < 2 else 0.0, params.r_eff_m)
        out.append(wheel_slip(state.omega[i], wv))
    return tuple(out)
