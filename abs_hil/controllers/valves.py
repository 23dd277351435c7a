"""Valve output: turns any torque controller's demand into apply / hold / dump per wheel.

The controller never reads the plant's pressure. It keeps its own estimate, as an ECU's
pressure model does: a copy of the modulator model with the nominal parameters, fed with
the valve modes it commanded and the master cylinder pressure implied by the driver's
demand. Each cycle the pressure demand T*/gain is compared with that estimate: apply above
a deadband, dump below it, hold inside it; a mode is kept at least ``valve_min_mode_s``,
which bounds the switching rate per wheel. A sliding-mode controller behind a valve output
runs with a boundary layer (``lagging_boundary_layer``): its sign function would ask for
full and zero pressure in turn, which no valve-driven caliper can follow.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import numpy as np

from abs_hil.contract.messages import VehicleEstimate
from abs_hil.controllers.base import BrakeCommand, Controller, ControllerConfig, Measurement
from abs_hil.core import hydraulics as hy
from abs_hil.core.actuators import HydraulicActuator
from abs_hil.core.compiled import compiled
from abs_hil.core.layout import offsets, pack, size
from abs_hil.core.slip import wheel_slip

#: The estimate is integrated at this step within a control period.
MODEL_STEP_S = 0.0005


class PressureEstimate:
    """The controller's model of the four calipers' pressure [bar]."""

    def __init__(self, config: ControllerConfig) -> None:
        self.config = config
        self.model = HydraulicActuator(config.hydraulics)
        self.gain = self.model.gain
        self._t = 0.0
        self._driver_torque: tuple[float, ...] | None = None  # the demand master_bar was last computed for

    def advance(self, modes: tuple[int, ...], driver_torque: tuple[float, ...], dt_s: float) -> None:
        """Feed this cycle's modes and let the model run one control period."""
        model = self.model
        if driver_torque != self._driver_torque:
            model.master_bar = tuple(hy.master_pressure(d, g) for d, g in zip(driver_torque, self.gain, strict=True))
            self._driver_torque = driver_torque
        model.command_valves(self._t, modes)
        n = max(1, round(dt_s / MODEL_STEP_S))
        self._t = model.advance_steps(self._t, dt_s / n, n)

    @property
    def pressure(self) -> np.ndarray:
        """The estimated caliper pressures [bar] (the model's own array: read, do not write)."""
        return self.model.pressure

    @property
    def accumulator_free(self) -> tuple[float, float]:
        """The free share of each circuit's low-pressure accumulator, 1 empty to 0 full."""
        capacity = self.config.hydraulics.accumulator_capacity_cm3
        a, b = self.model.accumulator_cm3.tolist()
        return 1.0 - a / capacity, 1.0 - b / capacity

    def releasable(self) -> int:
        """Bit i: the fluid in wheel i's caliper fits into its circuit's accumulator, so that
        a release would empty the brake at once rather than at the pump's rate."""
        capacity, model = self.config.hydraulics.accumulator_capacity_cm3, self.model
        room = [capacity - v for v in model.accumulator_cm3.tolist()]
        fluid = [p * c for p, c in zip(model.pressure.tolist(), model.compliance, strict=True)]
        return sum(1 << i for i in range(4) if fluid[i] <= room[hy.CIRCUIT[i]])

    @property
    def torque(self) -> tuple[float, float, float, float]:
        return tuple(self.model.torque.tolist())  # type: ignore[return-value]


class ValveSlots(NamedTuple):
    """The valve output's parameter vector (slot widths; see core/layout.py)."""

    gain: int = 4  # brake gain per wheel [N m/bar]
    deadband: int = 1  # [bar]
    min_mode: int = 1  # the minimum time in a mode [s]
    period: int = 1  # the control period [s]


class ValveMemory(NamedTuple):
    """Its memory, one row each, a column per wheel."""

    since: int = 1  # the time in the current mode [s]
    mode: int = 1  # that mode


PARAMS, MEMORY = offsets(ValveSlots), offsets(ValveMemory)


@compiled
def valve_mode(pressure_demand_bar: float, pressure_estimate_bar: float, deadband_bar: float) -> int:
    """Apply, hold or dump to bring the estimate to the demand, holding within the deadband."""
    error = pressure_demand_bar - pressure_estimate_bar
    return hy.APPLY if error > deadband_bar else (hy.DUMP if error < -deadband_bar else hy.HOLD)


#: A circuit's accumulator with less free room than this (a share of it) takes no full dump.
ACCUMULATOR_FULL_SHARE = 0.05
#: A wheel this deep in slip is locking: its dump goes first.
LOCKING_SLIP = 0.3


@compiled
def dump_priority(
    modes: np.ndarray, slip: np.ndarray, accumulator_free: tuple[float, float], rear_yields: bool
) -> None:
    """With a circuit's low-pressure accumulator full, only the pump makes room, as fast as it
    runs, and it serves a locking wheel first (in place): of two wheels that both dump while
    one of them is locking, the one deeper in slip dumps and the other holds. With
    ``rear_yields`` a rear wheel that is not locking holds rather than dumps, so that the
    room is there for the front wheel, which brakes most and which a friction drop locks at
    once: for a law that trims the pressure both ways around its demand (the valve output);
    a rule-based ABS dumps only in a wheel's unstable phase, and a rear wheel held there
    would lose its side force."""
    for i in range(4):
        j = 3 - i  # the diagonal partner: FL-RR, FR-RL (hy.CIRCUIT)
        full = accumulator_free[hy.CIRCUIT[i]] < ACCUMULATOR_FULL_SHARE
        if full and rear_yields and i >= 2 and modes[i] == hy.DUMP and slip[i] <= LOCKING_SLIP:
            modes[i] = hy.HOLD
        elif full and i < j and modes[i] == hy.DUMP and modes[j] == hy.DUMP and max(slip[i], slip[j]) > LOCKING_SLIP:
            modes[j if slip[i] >= slip[j] else i] = hy.HOLD


@compiled
def valve_output_modes(
    demand_nm: tuple[float, ...],
    pressure_bar: np.ndarray,
    omega: tuple[float, ...],
    omega_v: float,
    accumulator_free: tuple[float, float],
    memory: np.ndarray,
    params: np.ndarray,
) -> tuple[int, int, int, int]:
    """Each wheel's mode for the torque demand against the pressure estimate; a mode is
    kept until it has lasted the minimum time; then a full accumulator's room goes to the
    wheels that lock and to the front (``dump_priority``, on the wheel speeds ``omega``
    [rad/s] against the vehicle's ``omega_v``). Updates ``memory``."""
    modes = np.empty(4, dtype=np.int64)
    slip = np.empty(4)
    for i in range(4):
        wanted = valve_mode(demand_nm[i] / params[PARAMS.gain + i], pressure_bar[i], params[PARAMS.deadband])
        may_switch = memory[MEMORY.since, i] >= params[PARAMS.min_mode] - 1e-12
        modes[i] = wanted if may_switch else int(memory[MEMORY.mode, i])
        slip[i] = -wheel_slip(omega[i], omega_v)
    dump_priority(modes, slip, accumulator_free, True)
    for i in range(4):
        if modes[i] != memory[MEMORY.mode, i]:
            memory[MEMORY.since, i] = 0.0
        memory[MEMORY.mode, i] = modes[i]
        memory[MEMORY.since, i] += params[PARAMS.period]
    return modes[0], modes[1], modes[2], modes[3]


class ValveOutput(Controller):
    """Any torque controller, commanding valves: ``make_controller(name, cfg, output="valve")``.
    The estimate is its own; the law (and its reaction to lost sensors) the inner one's."""

    def __init__(self, inner: Controller, config: ControllerConfig) -> None:
        self.inner = inner
        self.name = inner.name
        super().__init__(dataclasses.replace(config, algo_params=None, algo_values=()))  # the parameters are the law's
        self.params = inner.params

    def restart(self) -> None:
        c = self.config
        self.inner.reset()
        self.pressure = PressureEstimate(c)
        self._params = pack(
            ValveSlots,
            gain=self.pressure.gain,
            deadband=c.valve_deadband_bar,
            min_mode=c.valve_min_mode_s,
            period=c.control_period_s,
        )
        self._memory = np.zeros((size(ValveMemory), 4))
        self._memory[MEMORY.mode] = hy.APPLY

    def control(self, m: Measurement, estimate: VehicleEstimate, caps: tuple[float, ...]) -> BrakeCommand:
        demand = self.inner.control(m, estimate, caps).brake_torque
        pressure, omega_v = self.pressure, estimate.v_ref / self.config.r_eff_m
        modes = valve_output_modes(
            demand, pressure.pressure, estimate.omega, omega_v, pressure.accumulator_free, self._memory, self._params
        )
        self.pressure.advance(modes, m.driver_torque, self.config.control_period_s)
        torque = self.pressure.torque
        self.inner.applied(torque)  # its observer must see what the valves deliver
        return BrakeCommand(torque, modes)

    def applied(self, brake_torque: tuple[float, ...]) -> None:
        super().applied(brake_torque)
        self.inner.applied(brake_torque)

    def releasable(self) -> int:
        return self.pressure.releasable()
