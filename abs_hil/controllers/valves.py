"""Valve output: turns any torque controller's demand into apply / hold / dump per wheel.

The controller never reads the plant's pressure. It keeps its own estimate, as an ECU's
pressure model does: a copy of the modulator model with the nominal parameters, fed with
the valve modes it commanded and the master cylinder pressure implied by the driver's
demand. Each cycle the pressure demand T*/gain is compared with that estimate: apply above
a deadband, dump below it, hold inside it; a mode is kept at least ``valve_min_mode_s``,
which bounds the switching rate per wheel. A sliding-mode controller behind a valve output
runs with a boundary layer (``valve_boundary_layer``): its sign function would ask for
full and zero pressure in turn, which no valve-driven caliper can follow.
"""

from __future__ import annotations

from abs_hil.controllers.base import BrakeCommand, Controller, ControllerConfig, Measurement
from plant_emulator import hydraulics as hy
from plant_emulator.actuators import HydraulicActuator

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
    def pressure(self) -> tuple[float, ...]:
        return tuple(self.model.pressure.tolist())

    @property
    def torque(self) -> tuple[float, float, float, float]:
        return tuple(self.model.torque.tolist())  # type: ignore[return-value]


def valve_mode(pressure_demand_bar: float, pressure_estimate_bar: float, deadband_bar: float) -> int:
    """Apply, hold or dump to bring the estimate to the demand, holding within the deadband."""
    error = pressure_demand_bar - pressure_estimate_bar
    return hy.APPLY if error > deadband_bar else (hy.DUMP if error < -deadband_bar else hy.HOLD)


class ValveOutput(Controller):
    """Any torque controller, commanding valves: ``make_controller(name, cfg, output="valve")``."""

    def __init__(self, inner: Controller, config: ControllerConfig) -> None:
        self.inner = inner
        self.name = inner.name
        super().__init__(config)

    def reset(self) -> None:
        self.inner.reset()
        self.estimate = PressureEstimate(self.config)
        self.modes = (hy.APPLY,) * 4
        self._since = [0.0] * 4  # s in the current mode

    def step(self, m: Measurement) -> BrakeCommand:
        c = self.config
        demand = self.inner.step(m).brake_torque
        p_hat = self.estimate.pressure
        modes = []
        for i in range(4):
            wanted = valve_mode(demand[i] / self.estimate.gain[i], p_hat[i], c.valve_deadband_bar)
            if wanted != self.modes[i] and self._since[i] >= c.valve_min_mode_s - 1e-12:
                self._since[i] = 0.0
            else:
                wanted = self.modes[i]
            modes.append(wanted)
            self._since[i] += c.control_period_s
        self.modes = tuple(modes)
        self.estimate.advance(self.modes, m.driver_torque, c.control_period_s)
        torque = self.estimate.torque
        self.inner.applied(torque)  # its observer must see what the valves deliver
        return BrakeCommand(torque, self.modes)
