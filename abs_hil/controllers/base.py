"""The controller interface shared by the offline loop and the CAN service.

A controller sees what a test-rig ECU gets (the paper's assumptions): the four wheel
speeds, the reference vehicle speed and acceleration (ground truth), the wheel loads and
the driver's brake demand. It returns one brake torque per wheel. It never sees the road
mu or the plant's internal state.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import ClassVar, NamedTuple


class Measurement(NamedTuple):
    """One control cycle's inputs. Wheels in FL, FR, RL, RR order."""

    t: float  # s
    omega: tuple[float, float, float, float]  # rad/s, wheel speeds
    v_ref: float  # m/s, reference vehicle speed
    a_ref: float  # m/s^2, reference vehicle acceleration (negative when braking)
    fz: tuple[float, float, float, float]  # N, wheel loads
    driver_torque: tuple[float, float, float, float]  # N m, the driver's brake demand per wheel


class BrakeCommand(NamedTuple):
    """One control cycle's output: brake torque per wheel [N m], >= 0."""

    brake_torque: tuple[float, float, float, float]


@dataclass(frozen=True)
class ControllerConfig:
    """What a controller knows of the vehicle and how it is tuned."""

    gains: tuple[float, float] = (17.0, 12.0)  # K_front, K_rear [1/s] (eq. 29)
    control_period_s: float = 0.001
    wheel_inertia_kgm2: float = 0.6  # nominal J_w (Table 2)
    r_eff_m: float = 0.353  # nominal r_eff (Table 2)
    max_torque_nm: float = 4000.0  # T_max
    observer_bandwidth_hz: float = 100.0  # NDOB bandwidth (paper section 6.1)
    tire_model_scale: float = 1.0  # nominal tire = scale * eq. 2 at mu 1; 1.15 = 15 % off


class Controller(ABC):
    """An ABS controller: ``step`` once per control period, ``reset`` between runs."""

    name: ClassVar[str]

    def __init__(self, config: ControllerConfig) -> None:
        self.config = config
        self.reset()

    def reset(self) -> None:  # noqa: B027 - stateless controllers need no reset
        """Forget all state (a new stop begins)."""

    @abstractmethod
    def step(self, m: Measurement) -> BrakeCommand:
        """Compute this cycle's brake command from this cycle's measurement."""
