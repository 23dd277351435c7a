"""What a controller gets each control cycle and what it answers: the contract's messages as
plain data, shared by the offline loop, the CAN nodes and the codec that packs them."""

from __future__ import annotations

from typing import NamedTuple


class Truth(NamedTuple):
    """The plant's truth a test bench has and no ECU does (VehicleReference, WheelLoads):
    for logs, KPIs and the bench-only ``--truth-inputs`` comparison."""

    v_ref: float  # m/s, true vehicle speed
    a_ref: float  # m/s^2, true vehicle acceleration (negative when braking)
    fz: tuple[float, float, float, float]  # N, true wheel loads


class Measurement(NamedTuple):
    """One control cycle's inputs, all floats (the compiled control laws are typed on them):
    what an ABS ECU measures. Wheels in FL, FR, RL, RR order."""

    t: float  # s, since the stop began (the ECU's own cycle count)
    omega: tuple[float, float, float, float]  # rad/s, the wheel-speed sensors
    accel: tuple[float, float]  # m/s^2, the inertial sensor's specific force x (negative when braking), y
    yaw_rate: float  # rad/s, the inertial sensor's yaw rate
    driver_torque: tuple[float, float, float, float]  # N m, the driver's brake demand per wheel
    truth: Truth | None = None  # the bench's truth, where the bus carries it
    held: int = 0  # bit i: wheel i's reading is its frame's last value, held over a lost frame


class BrakeCommand(NamedTuple):
    """One control cycle's output: brake torque per wheel [N m], >= 0, and, from a valve
    output, the valve modes (0 apply, 1 hold, 2 dump) that should produce it."""

    brake_torque: tuple[float, float, float, float]
    valve_modes: tuple[int, int, int, int] | None = None


class VehicleEstimate(NamedTuple):
    """What the controller knows of the vehicle this cycle: estimated from its sensors (or,
    with ``--truth-inputs``, the bench's truth), and its sensor monitoring's verdicts."""

    v_ref: float  # m/s
    a_ref: float  # m/s^2
    fz: tuple[float, float, float, float]  # N
    omega: tuple[float, float, float, float]  # rad/s, the wheel speeds, tyre tolerance compensated
    mode: int = 0  # ESTIMATED, TRUTH_INPUTS or WHEELS_ONLY (the DBC's EstimationMode)
    wheel_faults: int = 0  # bit i: wheel i's sensor is implausible (lost)
    inertial_fault: bool = False
    abs_off: bool = False  # more than one wheel sensor lost: base braking
    decel_seen: float = 0.0  # the stop's highest deceleration so far [m/s^2] (a lost wheel's cap)
    suspect_wheels: int = 0  # bit i: wheel i reads 0 while released and the car moves (lost, or locked)

    @property
    def degraded(self) -> bool:
        """Whether the controllers run in the degraded mode (controllers/axles.py): a wheel
        sensor lost, or a released wheel reading 0 (before a dropout is confirmed)."""
        return bool(self.wheel_faults or self.suspect_wheels)


ESTIMATED, TRUTH_INPUTS, WHEELS_ONLY = 0, 1, 2
