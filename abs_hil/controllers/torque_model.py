"""The controller's model of the torque its actuator delivers, as an ECU's actuator model.

A caliper does not follow a torque command at once: a lag actuator delays it, then lags and
slews it (core/actuators.py). The estimator's plausibility checks (the accelerometer against
the wheels' forces) and the disturbance observer need the torque that braked the wheels
over the last period, not the one commanded: a sliding-mode law's switching command is far
from what a slew-limited caliper delivers, and taken for the delivered torque it reads as a
road force the accelerometer does not see (the inertial sensor then looks faulty) and as a
disturbance the observer compensates. So the controller runs a copy of the actuator model
with its own nominal data, fed with its own commands: the valve output's pressure estimate
(valves.py) does the same for a modulator.
"""

from __future__ import annotations

from abs_hil.core.actuators import ActuatorParams, LagActuator

#: The model is integrated at this step within a control period [s].
MODEL_STEP_S = 0.0005


class TorqueEstimate:
    """The nominal lag actuator fed with the controller's commands: ``advance`` once per
    control period returns the mean torque it delivered over that period [N m]."""

    def __init__(self, params: ActuatorParams, control_period_s: float) -> None:
        self.model = LagActuator(params)
        self._steps = max(1, round(control_period_s / MODEL_STEP_S))
        self._h = control_period_s / self._steps
        self._t = 0.0

    def advance(self, brake_torque: tuple[float, ...]) -> tuple[float, ...]:
        """Command this cycle's torques and run the model over one control period."""
        model, h = self.model, self._h
        model.command(self._t, brake_torque)
        total = [0.0] * 4
        for _ in range(self._steps):
            applied = model.advance(self._t, h)
            total = [a + b for a, b in zip(total, applied, strict=True)]
            self._t += h
        return tuple(x / self._steps for x in total)

    def settle(self, brake_torque: tuple[float, ...]) -> None:
        """The driver brakes, not the controller (the modulator's failsafe): the caliper
        follows the driver's torque, so the model starts from it when control resumes."""
        self.model.settle(brake_torque)
