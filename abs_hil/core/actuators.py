"""Brake actuators: what turns a commanded brake torque into the torque at the wheel.

One small interface, chosen by name (``make_actuator("lag", ...)``), like python-can's
interfaces behind ``BusABC``. Each actuator holds per-wheel state and is advanced by
the plant at its integration step.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections import deque
from dataclasses import dataclass

import numpy as np

from abs_hil.core import hydraulics as hy
from abs_hil.core.compiled import compiled
from abs_hil.core.layout import pack


@dataclass(frozen=True)
class ActuatorParams:
    """Actuator parameters shared by the models; each model uses the ones it needs."""

    max_torque_nm: float = 4000.0  # caliper capacity T_max
    lag_tau_s: float = 0.005  # lag: first-order time constant
    slew_nm_per_s: float = 18000.0  # lag: slew-rate limit; the paper's IACA implies ~18 kN m/s (docs/physics.md)
    delay_s: float = 0.002  # lag: transport delay from command to caliper
    # hydraulic: an ABS modulator of a mid-size car (sources in the README, "Brake hydraulics")
    brake_gain_front_nm_per_bar: float = 20.0  # torque per caliper pressure, front
    brake_gain_rear_nm_per_bar: float = 12.0  # rear
    caliper_compliance_front_cm3_per_bar: float = 0.025  # dV/dp of caliper and hose, front
    caliper_compliance_rear_cm3_per_bar: float = 0.015  # rear
    inlet_flow_coeff: float = 2.7  # cm^3/(s sqrt(bar)): about 1200 bar/s into an empty front caliper
    outlet_flow_coeff: float = 6.8  # cm^3/(s sqrt(bar)): about 3000 bar/s out of a full one
    accumulator_capacity_cm3: float = 3.0  # low-pressure accumulator, per circuit
    accumulator_preload_bar: float = 2.0
    accumulator_stiffness_bar_per_cm3: float = 2.0
    pump_flow_cm3_per_s: float = 10.0  # return pump, per circuit
    valve_delay_s: float = 0.002  # solenoid switching delay
    valve_min_on_s: float = 0.004  # a valve state lasts at least this long


class Actuator(ABC):
    """Per-wheel brake actuator: ``command`` sets the demand, ``advance`` integrates."""

    name: str

    def __init__(self, params: ActuatorParams) -> None:
        self.params = params
        self.torque: list[float] = [0.0] * 4

    def clip(self, torque_nm: float) -> float:
        """A caliper can only squeeze: torque in [0, T_max] (a float: the compiled physics is
        typed on floats, and an integer would make it compile again)."""
        return float(min(max(torque_nm, 0.0), self.params.max_torque_nm))

    @abstractmethod
    def command(self, t: float, brake_torque: tuple[float, ...]) -> None:
        """Take a new torque command [N m] issued at time t [s]."""

    def command_valves(self, t: float, modes: tuple[int, ...]) -> None:
        """Take new valve modes (apply / hold / dump) issued at time t [s]."""
        raise ValueError(f"the {self.name} actuator takes brake torques, not valve modes (use hydraulic)")

    def base_braking(self, t: float, driver_torque: tuple[float, ...]) -> None:
        """ABS off: the driver's torque reaches the wheels."""
        self.command(t, driver_torque)

    @property
    def takes_valves(self) -> bool:
        return False

    @abstractmethod
    def advance(self, t: float, h: float) -> tuple[float, ...]:
        """Move the actuator state from t to t + h; return the torque applied over the step."""


class IdealActuator(Actuator):
    """The paper's actuator: torque as commanded, clipped to [0, T_max], no dynamics."""

    name = "ideal"

    def command(self, t: float, brake_torque: tuple[float, ...]) -> None:
        self.torque = [self.clip(tb) for tb in brake_torque]

    def advance(self, t: float, h: float) -> tuple[float, ...]:
        return tuple(self.torque)


class LagActuator(Actuator):
    """Transport delay, then a first-order lag whose rate is capped by a slew limit."""

    name = "lag"

    def __init__(self, params: ActuatorParams) -> None:
        super().__init__(params)
        self.torque = np.zeros(4)
        self._pending: deque[tuple[float, list[float]]] = deque()
        self._target = (0.0,) * 4

    def command(self, t: float, brake_torque: tuple[float, ...]) -> None:
        self._pending.append((t + self.params.delay_s, [self.clip(tb) for tb in brake_torque]))

    def advance(self, t: float, h: float) -> tuple[float, ...]:
        while self._pending and self._pending[0][0] <= t + 0.5 * h:  # delay to the nearest step
            self._target = tuple(self._pending.popleft()[1])
        p = self.params
        return lag_step(self.torque, self._target, math.exp(-h / p.lag_tau_s), p.slew_nm_per_s * h)


@compiled
def lag_step(
    torque: np.ndarray, target: tuple[float, float, float, float], decay: float, max_step: float
) -> tuple[float, float, float, float]:
    """One step of a first-order lag (``decay`` = exp(-h/tau)) towards the target torques
    [N m], each change capped at ``max_step`` (the slew limit), in place; returns the torque
    applied over the step (trapezoid)."""
    applied = np.empty(4)
    for i in range(4):
        start = torque[i]
        delta = min(max((target[i] - start) * (1.0 - decay), -max_step), max_step)
        torque[i] = start + delta
        applied[i] = 0.5 * (start + torque[i])
    return applied[0], applied[1], applied[2], applied[3]


class HydraulicActuator(Actuator):
    """Inlet and outlet valve per wheel, orifice flow, caliper compliance, a low-pressure
    accumulator and return pump per circuit (diagonal split: FL+RR, FR+RL). Driven by valve
    modes; each valve switches after ``valve_delay_s`` and holds a state at least
    ``valve_min_on_s``. Brake torque = brake gain x caliper pressure."""

    name = "hydraulic"

    def __init__(self, params: ActuatorParams, driver_torque: tuple[float, ...] = (0.0,) * 4) -> None:
        self._state = np.zeros(hy.STATE_SIZE)  # laid out as hydraulics.ModulatorState
        super().__init__(params)
        p = params
        self.gain = (p.brake_gain_front_nm_per_bar,) * 2 + (p.brake_gain_rear_nm_per_bar,) * 2
        self.compliance = (p.caliper_compliance_front_cm3_per_bar,) * 2 + (p.caliper_compliance_rear_cm3_per_bar,) * 2
        self._params = pack(
            hy.ModulatorParams,
            master=[hy.master_pressure(d, g) for d, g in zip(driver_torque, self.gain, strict=True)],
            gain=self.gain,
            compliance=self.compliance,
            inlet=p.inlet_flow_coeff,
            outlet=p.outlet_flow_coeff,
            acc_capacity=p.accumulator_capacity_cm3,
            acc_preload=p.accumulator_preload_bar,
            acc_stiffness=p.accumulator_stiffness_bar_per_cm3,
            pump_flow=p.pump_flow_cm3_per_s,
            max_torque=p.max_torque_nm,
        )
        self.modes = [hy.APPLY] * 4  # the valves' state now
        self._modes = np.array(self.modes, dtype=np.int64)  # the same, as the compiled step takes it
        self._wanted = [hy.APPLY] * 4  # the latest request that has passed the switching delay
        self._requested = tuple(self._wanted)  # the latest request
        self._pending: deque[tuple[float, tuple[int, ...]]] = deque()
        self._last_switch = [-math.inf] * 4
        self.switches = 0

    @property
    def pressure(self) -> np.ndarray:
        """Caliper pressure [bar] per wheel (a view of the state)."""
        return self._state[hy.STATE.pressure : hy.STATE.pressure + 4]

    @property
    def torque(self) -> np.ndarray:  # type: ignore[override]
        """Brake torque [N m] per wheel, gain x pressure (a view of the state)."""
        return self._state[hy.STATE.torque : hy.STATE.torque + 4]

    @torque.setter
    def torque(self, torque_nm: list[float]) -> None:
        self._state[hy.STATE.torque : hy.STATE.torque + 4] = torque_nm

    @property
    def accumulator_cm3(self) -> np.ndarray:
        """Fluid in each circuit's low-pressure accumulator [cm^3] (a view of the state)."""
        return self._state[hy.STATE.accumulator : hy.STATE.accumulator + 2]

    @property
    def master_bar(self) -> tuple[float, ...]:
        """Master cylinder pressure [bar] per wheel, as the driver's demand sets it."""
        return tuple(self._params[hy.PARAMS.master : hy.PARAMS.master + 4].tolist())

    @master_bar.setter
    def master_bar(self, bar: tuple[float, ...]) -> None:
        self._params[hy.PARAMS.master : hy.PARAMS.master + 4] = bar

    @property
    def takes_valves(self) -> bool:
        return True

    def command(self, t: float, brake_torque: tuple[float, ...]) -> None:
        raise ValueError("the hydraulic actuator is driven by valve modes: use a valve output (--output valve)")

    def command_valves(self, t: float, modes: tuple[int, ...]) -> None:
        modes = tuple(modes)
        if modes != self._requested:  # a repeated request would change nothing when it came due
            self._pending.append((t + self.params.valve_delay_s, modes))
            self._requested = modes

    def base_braking(self, t: float, driver_torque: tuple[float, ...]) -> None:
        """ABS off: the valves fall back to their rest state, inlet open, outlet closed."""
        self.command_valves(t, (hy.APPLY,) * 4)

    def _switch_valves(self, t: float) -> None:
        while self._pending and self._pending[0][0] <= t:
            self._wanted = list(self._pending.popleft()[1])
        for i, wanted in enumerate(self._wanted):
            if wanted != self.modes[i] and t - self._last_switch[i] >= self.params.valve_min_on_s - 1e-12:
                self.modes[i] = wanted
                self._last_switch[i] = t
                self.switches += 1
        self._modes[:] = self.modes

    def advance(self, t: float, h: float) -> tuple[float, ...]:
        pending = self._pending
        if (pending and pending[0][0] <= t) or self._wanted != self.modes:
            self._switch_valves(t)
        return hy.modulator_step(self._state, self._modes, self._params, h)

    def advance_steps(self, t: float, h: float, n: int) -> float:
        """``n`` steps of h [s] from t, exactly as ``n`` calls of ``advance`` would make them,
        with the steps between two possible valve switches in one compiled call (for a
        model whose applied torque is not needed step by step); returns the time after."""
        while n > 0:
            pending = self._pending
            if (pending and pending[0][0] <= t) or self._wanted != self.modes:
                self._switch_valves(t)
            k, t_next = 1, t + h
            if self._wanted == self.modes:  # only a request coming due can switch a valve
                due = pending[0][0] if pending else math.inf
                while k < n and t_next < due:
                    k += 1
                    t_next += h
            hy.modulator_steps(self._state, self._modes, self._params, h, k)
            t, n = t_next, n - k
        return t


ACTUATORS: dict[str, type[Actuator]] = {cls.name: cls for cls in (IdealActuator, LagActuator, HydraulicActuator)}


def make_actuator(
    name: str, params: ActuatorParams | None = None, driver_torque: tuple[float, ...] = (0.0,) * 4
) -> Actuator:
    """The actuator model called ``name`` (see ``ACTUATORS``); the hydraulic one needs the
    driver's torque, which sets its master cylinder pressure."""
    try:
        cls = ACTUATORS[name]
    except KeyError:
        raise ValueError(f"unknown actuator {name!r}; choose one of {', '.join(ACTUATORS)}") from None
    params = params or ActuatorParams()
    return HydraulicActuator(params, driver_torque) if cls is HydraulicActuator else cls(params)
