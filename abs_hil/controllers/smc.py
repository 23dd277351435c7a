"""Sliding mode control (eq. 27-34) and its nonlinear disturbance observer (eq. 23-26),
per wheel, in the signs of SPEC-NOTES (slip negative when braking).
"""

from __future__ import annotations

import math

from abs_hil.controllers.axles import coordinate_axles
from abs_hil.controllers.base import BrakeCommand, Controller, ControllerConfig, Measurement
from plant_emulator.tire import reference_slip_eq38, tire_force_x


def sliding_surface(slip: float, slip_ref: float) -> float:
    """s = lam - lam_ref (eq. 27)."""
    return slip - slip_ref


def nominal_slip_rate(
    slip: float, omega_v: float, domega_v: float, brake_torque: float, force_x_nominal: float, j: float, r_eff: float
) -> float:
    """f(lam, T_b): the slip dynamics the controller knows, eq. 18-21 without d (SPEC-NOTES)."""
    return (-(1.0 + slip) * domega_v / omega_v) - (r_eff * force_x_nominal + brake_torque) / (j * omega_v)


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
    """SMC brake torque T_bc (eq. 31-34, SPEC-NOTES signs; T_e = 0 while braking). With a
    boundary layer phi > 0 the sign function becomes sat(s / phi), the standard remedy
    when an actuator (a valve-driven caliper) cannot follow the switching."""
    if boundary_layer > 0.0:
        sgn = max(-1.0, min(1.0, s / boundary_layer))
    else:
        sgn = 1.0 if s > 0.0 else (-1.0 if s < 0.0 else 0.0)
    return -j * (1.0 + slip) * domega_v - r_eff * force_x_nominal - j * omega_v * dslip_ref + gain * j * omega_v * sgn


def observer_update(d_hat: float, slip_rate: float, f_nominal: float, pole: float) -> float:
    """NDOB (eq. 23-25 as corrected in SPEC-NOTES): d_hat/d = L/(s+L), discretised exactly.

    ``pole = exp(-L*Ts)`` keeps the 100 Hz bandwidth at the control period; the measured
    disturbance over the last period is the slip's rate minus the nominal model's.
    """
    return pole * d_hat + (1.0 - pole) * (slip_rate - f_nominal)


def disturbance_torque(d_hat: float, omega_v: float, j: float) -> float:
    """T_dob = J * omega_v * d_hat (eq. 26 with SPEC-NOTES' omega_v)."""
    return j * omega_v * d_hat


class SlidingMode(Controller):
    """SMC per wheel: tracks lam_ref = -lambda*(Fz) of eq. 38 with a sign-function reaching law."""

    name = "smc"
    uses_observer = False

    def reset(self) -> None:
        c = self.config
        self._pole = math.exp(-2.0 * math.pi * c.observer_bandwidth_hz * c.control_period_s)
        self._gain = (c.gains[0], c.gains[0], c.gains[1], c.gains[1])
        self._slip_ref_prev: list[float | None] = [None] * 4
        self._slip_prev: list[float | None] = [None] * 4
        self._torque_prev = [0.0] * 4
        self._d_hat = [0.0] * 4
        self._t_prev: float | None = None

    def applied(self, brake_torque: tuple[float, ...]) -> None:
        self._torque_prev = list(brake_torque)

    @property
    def d_hat(self) -> tuple[float, ...]:
        """The observer's current disturbance estimates [1/s] (zero without the observer)."""
        return tuple(self._d_hat)

    def step(self, m: Measurement) -> BrakeCommand:
        c: ControllerConfig = self.config
        j, r_eff, ts, scale = c.wheel_inertia_kgm2, c.r_eff_m, c.control_period_s, c.tire_model_scale
        omega_v = m.v_ref / r_eff
        domega_v = m.a_ref / r_eff
        slip_ref_prev, slip_prev, torque_prev, d_hat = (
            self._slip_ref_prev,
            self._slip_prev,
            self._torque_prev,
            self._d_hat,
        )
        out = []
        for i in range(4):
            fz = m.fz[i]
            slip = (m.omega[i] - omega_v) / omega_v
            slip_ref = -reference_slip_eq38(fz)
            dslip_ref = 0.0 if slip_ref_prev[i] is None else (slip_ref - slip_ref_prev[i]) / ts
            fx_nominal = scale * tire_force_x(slip, fz)
            s = sliding_surface(slip, slip_ref)
            torque = smc_brake_torque(
                slip, s, omega_v, domega_v, dslip_ref, fx_nominal, self._gain[i], j, r_eff, c.boundary_layer
            )
            if self.uses_observer:
                if slip_prev[i] is not None:
                    # f at the period's end (backward Euler): at low speed the slip settles
                    # faster than the control period, so f at its start would be mostly error.
                    f_nominal = nominal_slip_rate(slip, omega_v, domega_v, torque_prev[i], fx_nominal, j, r_eff)
                    d_hat[i] = observer_update(d_hat[i], (slip - slip_prev[i]) / ts, f_nominal, self._pole)
                torque += disturbance_torque(d_hat[i], omega_v, j)
            limit = min(c.max_torque_nm, m.driver_torque[i])
            torque = 0.0 if torque < 0.0 else (limit if torque > limit else torque)
            slip_ref_prev[i] = slip_ref
            slip_prev[i] = slip
            torque_prev[i] = torque
            out.append(torque)
        if c.select_low_rear or c.yaw_moment_limit:
            out = coordinate_axles(out, m.t, c)
            torque_prev[:] = out
        return BrakeCommand(tuple(out))


class SlidingModeNdob(SlidingMode):
    """SMC with the nonlinear disturbance observer's compensation T_dob added (eq. 26)."""

    name = "smc-ndob"
    uses_observer = True
