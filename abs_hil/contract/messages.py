"""What a controller gets each control cycle and what it answers: the contract's messages as
plain data, shared by the offline loop, the CAN nodes and the codec that packs them."""

from __future__ import annotations

from typing import NamedTuple


class Measurement(NamedTuple):
    """One control cycle's inputs, all floats (the compiled control laws are typed on them).
    Wheels in FL, FR, RL, RR order."""

    t: float  # s
    omega: tuple[float, float, float, float]  # rad/s, wheel speeds
    v_ref: float  # m/s, reference vehicle speed
    a_ref: float  # m/s^2, reference vehicle acceleration (negative when braking)
    fz: tuple[float, float, float, float]  # N, wheel loads
    driver_torque: tuple[float, float, float, float]  # N m, the driver's brake demand per wheel


class BrakeCommand(NamedTuple):
    """One control cycle's output: brake torque per wheel [N m], >= 0, and, from a valve
    output, the valve modes (0 apply, 1 hold, 2 dump) that should produce it."""

    brake_torque: tuple[float, float, float, float]
    valve_modes: tuple[int, int, int, int] | None = None
