"""Sliding mode control (eq. 27-34) and its nonlinear disturbance observer (eq. 23-26),
per wheel, in the signs of docs/physics.md (slip negative when braking).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from abs_hil.contract.messages import VehicleEstimate
from abs_hil.controllers.axles import DEGRADED_SLIP_SHARE, coordinate_axle_torques, front_allowance_nm
from abs_hil.controllers.base import BrakeCommand, Controller, Measurement
from abs_hil.controllers.estimation import blind_wheel_torque
from abs_hil.core.compiled import compiled
from abs_hil.core.layout import offsets, pack, size
from abs_hil.core.slip import wheel_slip
from abs_hil.core.tire import reference_slip_eq38, tire_force_x


@compiled
def sliding_surface(slip: float, slip_ref: float) -> float:
    """s = lam - lam_ref (eq. 27)."""
    return slip - slip_ref


@compiled
def nominal_slip_rate(
    slip: float, omega_v: float, domega_v: float, brake_torque: float, force_x_nominal: float, j: float, r_eff: float
) -> float:
    """f(lam, T_b): the slip dynamics the controller knows, eq. 18-21 without d (docs/physics.md)."""
    return (-(1.0 + slip) * domega_v / omega_v) - (r_eff * force_x_nominal + brake_torque) / (j * omega_v)


@compiled
def smc_brake_torque(
    slip: float,
    s: float,
    omega_v: float,
    domega_v: float,
    dslip_ref: float,
    force_x_nominal: float,
    gain: float,
    j: float,
    r_eff: float,
    boundary_layer: float = 0.0,
) -> float:
    """SMC brake torque T_bc (eq. 31-34, docs/physics.md signs; T_e = 0 while braking). With a
    boundary layer phi > 0 the sign function becomes sat(s / phi), the standard remedy
    when an actuator (a valve-driven caliper) cannot follow the switching."""
    if boundary_layer > 0.0:
        sgn = max(-1.0, min(1.0, s / boundary_layer))
    else:
        sgn = 1.0 if s > 0.0 else (-1.0 if s < 0.0 else 0.0)
    return -j * (1.0 + slip) * domega_v - r_eff * force_x_nominal - j * omega_v * dslip_ref + gain * j * omega_v * sgn


@compiled
def observer_update(d_hat: float, slip_rate: float, f_nominal: float, pole: float) -> float:
    """NDOB (eq. 23-25 as read in docs/physics.md): d_hat/d = L/(s+L), discretised exactly.

    ``pole = exp(-L*Ts)`` keeps the 100 Hz bandwidth at the control period; the measured
    disturbance over the last period is the slip's rate minus the nominal model's.
    """
    return pole * d_hat + (1.0 - pole) * (slip_rate - f_nominal)


@compiled
def disturbance_torque(d_hat: float, omega_v: float, j: float) -> float:
    """T_dob = J * omega_v * d_hat (eq. 26 read with omega_v, docs/physics.md)."""
    return j * omega_v * d_hat


class SmcMemory(NamedTuple):
    """The columns of the per-wheel controller memory (one row a wheel); NaN where there is
    no last value yet."""

    slip_ref_prev: int = 1  # last slip reference
    slip_prev: int = 1  # last slip
    torque_prev: int = 1  # last torque [N m]
    d_hat: int = 1  # the observer's estimate [1/s]


class SmcParams(NamedTuple):
    """The SMC parameter vector (slot widths; see core/layout.py)."""

    wheel_inertia: int = 1  # J [kg m^2]
    r_eff: int = 1  # [m]
    period: int = 1  # the control period [s]
    tire_scale: int = 1  # the nominal tire's scale
    boundary_layer: int = 1  # [slip]
    observer_pole: int = 1  # < 0: no observer
    max_torque: int = 1  # the caliper's torque limit [N m]
    yaw_limit: int = 1  # yaw moment limitation (1 on, 0 off)
    select_low: int = 1  # select-low on the rear axle (1 on, 0 off)


MEMORY, PARAMS = offsets(SmcMemory), offsets(SmcParams)


@compiled
def smc_wheels(
    memory: np.ndarray,
    omega: tuple[float, float, float, float],
    fz: tuple[float, float, float, float],
    driver_torque: tuple[float, float, float, float],
    gains: np.ndarray,
    v_ref: float,
    a_ref: float,
    allowance_nm: float,
    params: np.ndarray,
    caps: tuple[float, float, float, float],
    lost: int,
    decel_seen: float,
    degraded: bool,
) -> tuple[float, float, float, float]:
    """One control period of SMC (with the NDOB unless the pole is negative) for the four
    wheels: their brake torques in [0, min(driver, T_max)] [N m]; a wheel whose sensor is
    lost (bit i of ``lost``) takes its axle partner's, but no more than ``blind_wheel_torque``
    (``decel_seen`` the stop's highest deceleration) or its cap (0 while it is released first),
    before the axles are coordinated (the front difference within ``allowance_nm``; while
    ``degraded``, the degraded mode of controllers/axles.py); then each within its cap (the
    estimator's probe). ``memory`` (4 x 4, the columns above) is updated."""
    j, r_eff, ts = params[PARAMS.wheel_inertia], params[PARAMS.r_eff], params[PARAMS.period]
    tire_scale, boundary_layer = params[PARAMS.tire_scale], params[PARAMS.boundary_layer]
    observer_pole, t_max = params[PARAMS.observer_pole], params[PARAMS.max_torque]
    omega_v = v_ref / r_eff
    domega_v = a_ref / r_eff
    out = np.empty(4)
    for i in range(4):
        slip = wheel_slip(omega[i], omega_v)
        slip_ref = -reference_slip_eq38(fz[i])
        if degraded:  # the degraded mode (controllers/axles.py)
            slip_ref *= DEGRADED_SLIP_SHARE[i // 2]
        last_ref = memory[i, MEMORY.slip_ref_prev]
        dslip_ref = 0.0 if math.isnan(last_ref) else (slip_ref - last_ref) / ts
        fx_nominal = tire_scale * tire_force_x(slip, fz[i], 1.0)
        s = sliding_surface(slip, slip_ref)
        torque = smc_brake_torque(slip, s, omega_v, domega_v, dslip_ref, fx_nominal, gains[i], j, r_eff, boundary_layer)
        if observer_pole >= 0.0:
            last_slip = memory[i, MEMORY.slip_prev]
            if not math.isnan(last_slip):
                # f at the period's end (backward Euler): at low speed the slip settles
                # faster than the control period, so f at its start would be mostly error.
                f_nominal = nominal_slip_rate(
                    slip, omega_v, domega_v, memory[i, MEMORY.torque_prev], fx_nominal, j, r_eff
                )
                memory[i, MEMORY.d_hat] = observer_update(
                    memory[i, MEMORY.d_hat], (slip - last_slip) / ts, f_nominal, observer_pole
                )
            torque += disturbance_torque(memory[i, MEMORY.d_hat], omega_v, j)
        limit = driver_torque[i] if driver_torque[i] < t_max else t_max
        torque = 0.0 if torque < 0.0 else (limit if torque > limit else torque)
        memory[i, MEMORY.slip_ref_prev] = slip_ref
        memory[i, MEMORY.slip_prev] = slip
        memory[i, MEMORY.torque_prev] = torque
        out[i] = torque
    for i in range(4):
        if lost >> i & 1:
            out[i] = min(out[i ^ 1], blind_wheel_torque(decel_seen, fz[i], r_eff), caps[i])
    # after the lost wheel's caps (the blind wheel's, and its release), so that its partner is held to them
    if degraded:
        coordinate_axle_torques(out, 0.0, True, True)
    elif params[PARAMS.yaw_limit] or params[PARAMS.select_low]:
        coordinate_axle_torques(out, allowance_nm, params[PARAMS.yaw_limit] != 0.0, params[PARAMS.select_low] != 0.0)
    for i in range(4):
        out[i] = min(out[i], caps[i])
        memory[i, MEMORY.torque_prev] = out[i]
    return out[0], out[1], out[2], out[3]


class SlidingMode(Controller):
    """SMC per wheel: tracks lam_ref = -lambda*(Fz) of eq. 38 with a sign-function reaching law."""

    name = "smc"
    uses_gains = True
    uses_observer = False
    default_gains = (54.0, 24.0)  # Table 3's dry-road gains: on low mu the paper's 51/35 buy nothing (docs/model.md)

    def restart(self) -> None:
        c = self.config
        pole = math.exp(-2.0 * math.pi * c.observer_bandwidth_hz * c.control_period_s)
        self._params = pack(
            SmcParams,
            wheel_inertia=c.wheel_inertia_kgm2,
            r_eff=c.r_eff_m,
            period=c.control_period_s,
            tire_scale=c.tire_model_scale,
            boundary_layer=c.smc_boundary_layer(),
            observer_pole=pole if self.uses_observer else -1.0,
            max_torque=c.max_torque_nm,
            yaw_limit=float(c.yaw_moment_limit),
            select_low=float(c.select_low_rear),
        )
        self._gains = np.array((c.gains[0], c.gains[0], c.gains[1], c.gains[1]), dtype=float)
        self._memory = np.full((4, size(SmcMemory)), math.nan)
        self._memory[:, MEMORY.d_hat] = 0.0
        self._memory[:, MEMORY.torque_prev] = 0.0

    def applied(self, brake_torque: tuple[float, ...]) -> None:
        super().applied(brake_torque)
        self._memory[:, MEMORY.torque_prev] = brake_torque

    @property
    def d_hat(self) -> tuple[float, ...]:
        """The observer's current disturbance estimates [1/s] (zero without the observer)."""
        return tuple(self._memory[:, MEMORY.d_hat].tolist())

    def control(self, m: Measurement, estimate: VehicleEstimate, caps: tuple[float, ...]) -> BrakeCommand:
        e = estimate
        allowance_nm = front_allowance_nm(m.t, self.config)
        torque = smc_wheels(
            self._memory,
            e.omega,
            e.fz,
            m.driver_torque,
            self._gains,
            e.v_ref,
            e.a_ref,
            allowance_nm,
            self._params,
            caps,
            e.wheel_faults,
            e.decel_seen,
            e.degraded,
        )
        return BrakeCommand(torque)


class SlidingModeNdob(SlidingMode):
    """SMC with the nonlinear disturbance observer's compensation T_dob added (eq. 26)."""

    name = "smc-ndob"
    uses_observer = True
    default_gains = (17.0, 12.0)  # Table 3's dry-road gains, on every road (docs/model.md)
