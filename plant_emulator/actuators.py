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


@dataclass(frozen=True)
class ActuatorParams:
    """Actuator parameters shared by the models; each model uses the ones it needs."""

    max_torque_nm: float = 4000.0  # caliper capacity T_max
    lag_tau_s: float = 0.005  # lag: first-order time constant
    slew_nm_per_s: float = 18000.0  # lag: slew-rate limit; the paper's IACA implies ~18 kN m/s (SPEC-NOTES)
    delay_s: float = 0.002  # lag: transport delay from command to caliper


class Actuator(ABC):
    """Per-wheel brake actuator: ``command`` sets the demand, ``advance`` integrates."""

    name: str

    def __init__(self, params: ActuatorParams) -> None:
        self.params = params
        self.torque: list[float] = [0.0] * 4

    def clip(self, torque_nm: float) -> float:
        """A caliper can only squeeze: torque in [0, T_max]."""
        return min(max(torque_nm, 0.0), self.params.max_torque_nm)

    @abstractmethod
    def command(self, t: float, brake_torque: tuple[float, ...]) -> None:
        """Take a new torque command [N m] issued at time t [s]."""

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
        self._pending: deque[tuple[float, list[float]]] = deque()
        self._target = [0.0] * 4

    def command(self, t: float, brake_torque: tuple[float, ...]) -> None:
        self._pending.append((t + self.params.delay_s, [self.clip(tb) for tb in brake_torque]))

    def advance(self, t: float, h: float) -> tuple[float, ...]:
        while self._pending and self._pending[0][0] <= t + 0.5 * h:  # delay to the nearest step
            self._target = self._pending.popleft()[1]
        p = self.params
        max_step = p.slew_nm_per_s * h
        gain = 1.0 - math.exp(-h / p.lag_tau_s)
        applied = []
        for i, target in enumerate(self._target):
            start = self.torque[i]
            delta = min(max((target - start) * gain, -max_step), max_step)
            self.torque[i] = start + delta
            applied.append(0.5 * (start + self.torque[i]))
        return tuple(applied)


ACTUATORS: dict[str, type[Actuator]] = {cls.name: cls for cls in (IdealActuator, LagActuator)}


def make_actuator(name: str, params: ActuatorParams | None = None) -> Actuator:
    """The actuator model called ``name`` (see ``ACTUATORS``)."""
    try:
        cls = ACTUATORS[name]
    except KeyError:
        raise ValueError(f"unknown actuator {name!r}; choose one of {', '.join(ACTUATORS)}") from None
    return cls(params or ActuatorParams())
