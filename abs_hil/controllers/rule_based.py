"""A threshold ABS of the kind industry uses, as the baseline every engineer compares
against: per wheel a small state machine on wheel deceleration and slip that commands the
valves (hold, dump, stepped re-apply). Its parameters are one YAML file
(``rule_based.yaml`` beside this module documents them; ``--algo-params`` overrides them).

With a torque actuator (ideal, lag) it outputs the torque its own pressure model expects
from those valve modes, so the same logic runs on every actuator.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from abs_hil.contract.messages import VehicleEstimate
from abs_hil.controllers.axles import DEGRADED_SLIP_SHARE, front_allowance_nm
from abs_hil.controllers.base import BrakeCommand, Controller, ControllerConfig, Measurement
from abs_hil.controllers.estimation import BLIND_SHARE, blind_wheel_torque
from abs_hil.controllers.params import parameter
from abs_hil.controllers.valves import PressureEstimate, dump_priority
from abs_hil.core import hydraulics as hy
from abs_hil.core.compiled import compiled
from abs_hil.core.layout import offsets, pack, size
from abs_hil.core.slip import wheel_slip


@dataclass(frozen=True)
class RuleParams:
    """Thresholds and timing of the rule-based ABS (see rule_based.yaml for their origin)."""

    slip_hold: float = parameter(0.12, 0.05, 0.20)
    slip_dump: float = parameter(0.16, 0.08, 0.30)
    decel_threshold_mps2: float = parameter(-70.0, -150.0, -20.0, "m/s^2")
    accel_threshold_mps2: float = parameter(100.0, 20.0, 200.0, "m/s^2")
    reaccel_threshold_mps2: float = parameter(40.0, 10.0, 100.0, "m/s^2")
    reapply_fast_fraction: float = parameter(0.9, 0.5, 1.0)
    reapply_apply_s: float = parameter(0.004, 0.002, 0.02, "s")
    reapply_hold_s: float = parameter(0.008, 0.002, 0.03, "s")
    derivative_filter_s: float = parameter(0.004, 0.001, 0.02, "s")


class RuleSlots(NamedTuple):
    """The rule vector the compiled logic takes (slot widths; see core/layout.py)."""

    slip_hold: int = 1  # RuleParams' thresholds and timing ...
    slip_dump: int = 1
    decel_threshold: int = 1
    accel_threshold: int = 1
    reaccel_threshold: int = 1
    reapply_fast_fraction: int = 1
    reapply_apply: int = 1
    reapply_hold: int = 1
    filter_gain: int = 1  # ... the acceleration filter's gain per period
    r_eff: int = 1  # [m]
    period: int = 1  # [s]
    yaw_limit: int = 1  # the axle coordination: yaw moment limitation (1 on, 0 off)
    select_low: int = 1  # select-low on the rear axle (1 on, 0 off)
    deadband: int = 1  # the valve deadband [bar]
    gain: int = 4  # the brake gain per wheel [N m/bar]


class RuleMemory(NamedTuple):
    """Per-wheel memory, one row a wheel."""

    accel_filtered: int = 1  # the filtered wheel acceleration [m/s^2]
    omega_prev: int = 1  # the last wheel speed [rad/s] (nan before the first)
    pulse_t: int = 1  # time into the stepped re-apply [s]
    lock_bar: int = 1  # the pressure where the last dump began [bar] (nan: none yet)
    mode: int = 1  # the mode commanded last


RULES, MEMORY = offsets(RuleSlots), offsets(RuleMemory)


def rule_vector(p: RuleParams, config: ControllerConfig) -> np.ndarray:
    """The parameters as the compiled logic takes them (one array: few arguments to pass)."""
    c = config
    filter_gain = -math.expm1(-c.control_period_s / p.derivative_filter_s)  # first-order filter, exact per period
    return pack(
        RuleSlots,
        slip_hold=p.slip_hold,
        slip_dump=p.slip_dump,
        decel_threshold=p.decel_threshold_mps2,
        accel_threshold=p.accel_threshold_mps2,
        reaccel_threshold=p.reaccel_threshold_mps2,
        reapply_fast_fraction=p.reapply_fast_fraction,
        reapply_apply=p.reapply_apply_s,
        reapply_hold=p.reapply_hold_s,
        filter_gain=filter_gain,
        r_eff=c.r_eff_m,
        period=c.control_period_s,
        yaw_limit=float(c.yaw_moment_limit),
        select_low=float(c.select_low_rear),
        deadband=c.valve_deadband_bar,
        gain=(c.hydraulics.brake_gain_front_nm_per_bar,) * 2 + (c.hydraulics.brake_gain_rear_nm_per_bar,) * 2,
    )


@compiled
def wheel_deceleration(omega: float, omega_prev: float, r_eff_m: float, dt_s: float) -> float:
    """Circumferential wheel acceleration r dw/dt [m/s^2] (negative when braking). The logic
    uses it relative to the vehicle's deceleration, so that one threshold serves every mu."""
    return r_eff_m * (omega - omega_prev) / dt_s


@compiled
def valve_rule(slip: float, accel: float, rules: np.ndarray, degraded: bool = False) -> int:
    """The threshold rules, in order (slip positive here: 0.1 = 10 %; accel relative to the
    vehicle): dump beyond the dump slip until the wheel re-accelerates (in the degraded mode,
    where a blind wheel follows this one's modes, until the slip is back: the blind wheel
    needs the margin), or on -a above the hold slip; hold while the wheel re-accelerates
    beyond +a, or above the hold slip; apply otherwise."""
    recovering = accel > rules[RULES.reaccel_threshold] and not degraded
    if (slip > rules[RULES.slip_dump] and not recovering) or (
        accel < rules[RULES.decel_threshold] and slip > rules[RULES.slip_hold]
    ):
        return hy.DUMP
    if accel > rules[RULES.accel_threshold] or slip > rules[RULES.slip_hold]:
        return hy.HOLD
    return hy.APPLY


@compiled
def coordinate_axle_modes(
    modes: np.ndarray,
    pressure: np.ndarray,
    allowance_bar: float,
    deadband_bar: float,
    yaw_limit: bool,
    select_low: bool,
) -> None:
    """Axle coordination in valve modes (see controllers/axles.py), in place: the high-mu
    front wheel may not build pressure past the low one's plus the allowance (hold, or dump
    beyond the deadband); with select-low the rear wheel nearer to locking sets both
    (dump > hold > apply)."""
    if yaw_limit:
        cap = min(pressure[0], pressure[1]) + allowance_bar
        for i in range(2):
            if pressure[i] > cap:
                modes[i] = max(modes[i], hy.HOLD if pressure[i] < cap + deadband_bar else hy.DUMP)
    if select_low:
        modes[2] = modes[3] = max(modes[2], modes[3])


@compiled
def rule_modes(
    memory: np.ndarray,
    omega: tuple[float, ...],
    v_ref: float,
    a_ref: float,
    pressure: np.ndarray,
    allowance_bar: float,
    rules: np.ndarray,
    caps: tuple[float, float, float, float],
    lost: int,
    fz: tuple[float, float, float, float],
    decel_seen: float,
    degraded: bool,
    accumulator_free: tuple[float, float],
) -> tuple[int, int, int, int]:
    """One period of the logic: the valve mode of each wheel from its slip and filtered
    acceleration; with pressure memory, a dump remembers where it began, and re-apply near
    that pressure goes in steps; a wheel whose sensor is lost (bit i of ``lost``) takes its
    axle partner's mode; then the axles are coordinated (while ``degraded``, in the degraded
    mode of controllers/axles.py, every wheel judged at a share of its slip thresholds); the
    lost wheel builds no more pressure than its partner has or than a blind wheel may take
    (``decel_seen`` the stop's highest deceleration; and a share of the pressure at which it
    last began to lock, its own road's), and a wheel capped at 0 (the estimator's
    probe, or a lost wheel's first release) dumps. Updates ``memory``."""
    dt, r_eff = rules[RULES.period], rules[RULES.r_eff]
    omega_v = v_ref / r_eff
    modes = np.empty(4, dtype=np.int64)
    slips = np.empty(4)
    for i in range(4):
        row = memory[i]
        if not math.isnan(row[MEMORY.omega_prev]):
            raw = wheel_deceleration(omega[i], row[MEMORY.omega_prev], r_eff, dt) - a_ref
            row[MEMORY.accel_filtered] += (raw - row[MEMORY.accel_filtered]) * rules[RULES.filter_gain]
        row[MEMORY.omega_prev] = omega[i]
        slip = -wheel_slip(omega[i], omega_v)  # the rules read the slip's magnitude
        if degraded:  # the degraded mode: the thresholds at a share of the slip
            slip /= DEGRADED_SLIP_SHARE[i // 2]
        slips[i] = slip
        mode = valve_rule(slip, row[MEMORY.accel_filtered], rules, degraded)
        if mode == hy.DUMP and row[MEMORY.mode] != hy.DUMP and not lost >> i & 1:  # a lost wheel's is its last
            row[MEMORY.lock_bar] = pressure[i]
        elif (
            mode == hy.APPLY
            and not math.isnan(row[MEMORY.lock_bar])
            and pressure[i] >= rules[RULES.reapply_fast_fraction] * row[MEMORY.lock_bar]
        ):
            # near the remembered lock-up level: re-apply in steps
            into = row[MEMORY.pulse_t] % (rules[RULES.reapply_apply] + rules[RULES.reapply_hold])
            mode = hy.APPLY if into < rules[RULES.reapply_apply] - 1e-12 else hy.HOLD
            row[MEMORY.pulse_t] += dt
        modes[i] = mode
    for i in range(4):
        if lost >> i & 1:  # its partner's mode (FL-FR, RL-RR: pairs 0-1, 2-3)
            modes[i] = modes[i ^ 1]
    if degraded:
        coordinate_axle_modes(modes, pressure, 0.0, rules[RULES.deadband], True, True)
    else:
        coordinate_axle_modes(
            modes,
            pressure,
            allowance_bar,
            rules[RULES.deadband],
            rules[RULES.yaw_limit] != 0.0,
            rules[RULES.select_low] != 0.0,
        )
    dump_priority(modes, slips, accumulator_free, False)
    for i in range(4):
        if lost >> i & 1:  # but no more pressure than its partner's, or than a blind wheel may take
            limit = min(blind_wheel_torque(decel_seen, fz[i], r_eff) / rules[RULES.gain + i], pressure[i ^ 1])  # [bar]
            if not math.isnan(memory[i, MEMORY.lock_bar]):  # where it last began to lock: its own road
                limit = min(limit, BLIND_SHARE * memory[i, MEMORY.lock_bar])
            if pressure[i] > limit + rules[RULES.deadband]:
                modes[i] = hy.DUMP
            elif modes[i] == hy.APPLY and pressure[i] >= limit:
                modes[i] = hy.HOLD
        if caps[i] <= 0.0:
            modes[i] = hy.DUMP
        memory[i, MEMORY.mode] = modes[i]
    return modes[0], modes[1], modes[2], modes[3]


class RuleBased(Controller):
    """Threshold ABS: dump beyond the dump slip or on -a, hold through +a or above the hold
    slip, re-apply fast up to a fraction of the pressure at which the last dump began
    (pressure memory), then in steps."""

    name = "rule-based"
    commands_valves = True
    Params = RuleParams

    def restart(self) -> None:
        c = self.config
        self._rules = rule_vector(self.params, c)
        self.pressure = PressureEstimate(c)
        self._memory = np.zeros((4, size(RuleMemory)))
        self._memory[:, MEMORY.omega_prev] = self._memory[:, MEMORY.lock_bar] = math.nan
        self._memory[:, MEMORY.mode] = hy.APPLY

    def releasable(self) -> int:
        return self.pressure.releasable()

    def control(self, m: Measurement, estimate: VehicleEstimate, caps: tuple[float, ...]) -> BrakeCommand:
        c, e = self.config, estimate
        allowance_bar = front_allowance_nm(m.t, c) / self.pressure.gain[0]
        modes = rule_modes(
            self._memory,
            e.omega,
            e.v_ref,
            e.a_ref,
            self.pressure.pressure,
            allowance_bar,
            self._rules,
            caps,
            e.wheel_faults,
            e.fz,
            e.decel_seen,
            e.degraded,
            self.pressure.accumulator_free,
        )
        self.pressure.advance(modes, m.driver_torque, c.control_period_s)
        return BrakeCommand(self.pressure.torque, modes)  # type: ignore[arg-type]
