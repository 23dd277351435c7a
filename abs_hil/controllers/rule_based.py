"""A threshold ABS of the kind industry uses, as the baseline every engineer compares
against: per wheel a small state machine on wheel deceleration and slip that commands the
valves (hold, dump, stepped re-apply). Its parameters are one YAML file
(``rule_based.yaml`` beside this module, or ``ControllerConfig.rule_params``).

With a torque actuator (ideal, lag) it outputs the torque its own pressure model expects
from those valve modes, so the same logic runs on every actuator.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path

import yaml

from abs_hil.controllers.axles import front_allowance_nm
from abs_hil.controllers.base import BrakeCommand, Controller, Measurement
from abs_hil.controllers.valves import PressureEstimate
from plant_emulator import hydraulics as hy

DEFAULT_PARAMS = Path(__file__).with_name("rule_based.yaml")


@dataclass(frozen=True)
class RuleParams:
    """Thresholds and timing of the rule-based ABS (see rule_based.yaml for their origin)."""

    slip_hold: float = 0.12
    slip_dump: float = 0.16
    decel_threshold_mps2: float = -70.0
    accel_threshold_mps2: float = 100.0
    reapply_fast_fraction: float = 0.9
    reapply_apply_s: float = 0.004
    reapply_hold_s: float = 0.008
    derivative_filter_s: float = 0.004


def load_rule_params(path: str | Path | None = None) -> RuleParams:
    """The parameters from YAML; a wrong key or value is a one-line ValueError."""
    path = Path(path or DEFAULT_PARAMS)
    try:
        raw = yaml.safe_load(path.read_text(encoding="utf-8")) or {}
    except (OSError, yaml.YAMLError) as exc:
        raise ValueError(f"{path}: cannot read rule-based parameters: {type(exc).__name__}") from None
    known = {f.name for f in dataclasses.fields(RuleParams)}
    if not isinstance(raw, dict):
        raise ValueError(f"{path}: expected a mapping of parameters")
    for key, value in raw.items():
        if key not in known:
            raise ValueError(f"{path}: {key}: unknown key (expected one of: {', '.join(sorted(known))})")
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise ValueError(f"{path}: {key}: expected a finite number")
    return RuleParams(**{k: float(v) for k, v in raw.items()})


def wheel_deceleration(omega: float, omega_prev: float, r_eff_m: float, dt_s: float) -> float:
    """Circumferential wheel acceleration r dw/dt [m/s^2] (negative when braking). The logic
    uses it relative to the vehicle's deceleration, so that one threshold serves every mu."""
    return r_eff_m * (omega - omega_prev) / dt_s


def valve_rule(slip: float, accel: float, p: RuleParams) -> int:
    """The threshold rules, in order (slip positive here: 0.1 = 10 %; accel relative to the
    vehicle): dump beyond the dump slip, or on -a above the hold slip; hold while the wheel
    re-accelerates beyond +a, or above the hold slip; apply otherwise."""
    if slip > p.slip_dump or (accel < p.decel_threshold_mps2 and slip > p.slip_hold):
        return hy.DUMP
    if accel > p.accel_threshold_mps2 or slip > p.slip_hold:
        return hy.HOLD
    return hy.APPLY


class RuleBased(Controller):
    """Threshold ABS: dump beyond the dump slip or on -a, hold through +a or above the hold
    slip, re-apply fast up to a fraction of the pressure at which the last dump began
    (pressure memory), then in steps."""

    name = "rule-based"

    def reset(self) -> None:
        self.params = load_rule_params(self.config.rule_params)
        self.estimate = PressureEstimate(self.config)
        self.modes = [hy.APPLY] * 4
        self._accel = [0.0] * 4
        self._omega_prev: list[float | None] = [None] * 4
        self._pulse_t = [0.0] * 4  # s into the stepped re-apply pattern
        self._lock_bar: list[float | None] = [None] * 4  # pressure memory: where the last dump began

    def step(self, m: Measurement) -> BrakeCommand:
        c, p = self.config, self.params
        dt = c.control_period_s
        filt = -math.expm1(-dt / p.derivative_filter_s)
        omega_v = m.v_ref / c.r_eff_m
        pressure = self.estimate.pressure
        modes = []
        for i in range(4):
            prev = self._omega_prev[i]
            if prev is not None:
                raw = wheel_deceleration(m.omega[i], prev, c.r_eff_m, dt) - m.a_ref
                self._accel[i] += (raw - self._accel[i]) * filt
            self._omega_prev[i] = m.omega[i]
            slip = (omega_v - m.omega[i]) / omega_v if omega_v > 0.0 else 0.0
            mode = valve_rule(slip, self._accel[i], p)
            memory = self._lock_bar[i]
            if mode == hy.DUMP and self.modes[i] != hy.DUMP:
                self._lock_bar[i] = pressure[i]
            elif mode == hy.APPLY and memory is not None and pressure[i] >= p.reapply_fast_fraction * memory:
                # near the remembered lock-up level: re-apply in steps
                into = self._pulse_t[i] % (p.reapply_apply_s + p.reapply_hold_s)
                mode = hy.APPLY if into < p.reapply_apply_s - 1e-12 else hy.HOLD
                self._pulse_t[i] += dt
            modes.append(mode)
        if c.yaw_moment_limit:  # the high-mu front wheel may not build pressure past the allowance
            gain = self.estimate.gain[0]
            cap = min(pressure[0], pressure[1]) + front_allowance_nm(m.t, c) / gain
            for i in (0, 1):
                if pressure[i] > cap:
                    modes[i] = max(modes[i], hy.HOLD if pressure[i] < cap + c.valve_deadband_bar else hy.DUMP)
        if c.select_low_rear:  # the rear wheel nearer to locking sets both: dump > hold > apply
            modes[2] = modes[3] = max(modes[2], modes[3])
        self.modes = modes
        out = tuple(modes)
        self.estimate.advance(out, m.driver_torque, dt)
        return BrakeCommand(self.estimate.torque, out)  # type: ignore[arg-type]
