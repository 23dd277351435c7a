"""The controller's model of the torque its actuator delivers, as an ECU's actuator model.

A caliper does not follow a torque command at once: a lag actuator delays it, then lags and
slews it (core/actuators.py). The estimator's plausibility checks (the accelerometer against
the wheels' forces) and the disturbance observer need the torque that braked the wheels
over the last period, not the one commanded: a sliding-mode law's switching command is far
from what a slew-limited caliper delivers, and taken for the delivered torque it reads as a
road force the accelerometer does not see (the inertial sensor then looks faulty) and as a
disturbance the observer compensates. So the controller runs the actuator's own equations
with its nominal data, fed with its own commands: the valve output's pressure estimate
(valves.py) does the same for a modulator. One compiled call a control period.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from abs_hil.core.actuators import ActuatorParams, lag_step
from abs_hil.core.compiled import compiled
from abs_hil.core.layout import offsets, size

#: The model is integrated at this step within a control period [s].
MODEL_STEP_S = 0.0005


class LagState(NamedTuple):
    """The model's state (slot widths): the caliper, and the commands still in the delay."""

    torque: int = 4  # the caliper's torque [N m]
    target: int = 4  # the command the lag follows now [N m]
    step: int = 1  # model steps so far
    first: int = 1  # the oldest pending command's row
    count: int = 1  # pending commands


STATE = offsets(LagState)


@compiled
def lag_model_period(
    state: np.ndarray,
    pending: np.ndarray,
    command: tuple,
    steps: int,
    delay_steps: int,
    decay: float,
    max_step: float,
) -> tuple[float, float, float, float]:
    """Issue ``command`` now and run ``steps`` model steps: the command comes due
    ``delay_steps`` later (the plant's delay to the nearest step), each step's target is the
    newest command due, and the caliper follows it through ``lag_step``. ``pending`` holds
    the commands in the delay, a row each: due step, four torques. Returns the mean torque
    delivered over the period [N m]."""
    rows = pending.shape[0]
    now, first, count = int(state[STATE.step]), int(state[STATE.first]), int(state[STATE.count])
    row = (first + count) % rows
    pending[row, 0] = now + delay_steps
    for i in range(4):
        pending[row, 1 + i] = command[i]
    count += 1
    torque = state[STATE.torque : STATE.torque + 4]
    total = np.zeros(4)
    for _ in range(steps):
        while count > 0 and pending[first, 0] <= now:
            for i in range(4):
                state[STATE.target + i] = pending[first, 1 + i]
            first, count = (first + 1) % rows, count - 1
        target = state[STATE.target : STATE.target + 4]
        a = lag_step(torque, (target[0], target[1], target[2], target[3]), decay, max_step)
        for i in range(4):
            total[i] += a[i]
        now += 1
    state[STATE.step], state[STATE.first], state[STATE.count] = now, first, count
    return total[0] / steps, total[1] / steps, total[2] / steps, total[3] / steps


class TorqueEstimate:
    """The nominal lag actuator fed with the controller's commands: ``advance`` once per
    control period returns the mean torque it delivered over that period [N m]."""

    def __init__(self, params: ActuatorParams, control_period_s: float) -> None:
        self._steps = max(1, round(control_period_s / MODEL_STEP_S))
        h = control_period_s / self._steps
        self._delay_steps = round(params.delay_s / h)
        self._decay, self._max_step = math.exp(-h / params.lag_tau_s), params.slew_nm_per_s * h
        self._max_torque = params.max_torque_nm
        self._state = np.zeros(size(LagState))
        # a command waits delay_steps: at most that many periods' commands are pending at once
        self._pending = np.zeros((self._delay_steps // self._steps + 2, 5))

    def _clip(self, brake_torque: tuple[float, ...]) -> tuple[float, ...]:
        """The torques as the caliper takes them: in [0, T_max], floats (the compiled step is typed on them)."""
        return tuple(float(min(max(t, 0.0), self._max_torque)) for t in brake_torque)

    def advance(self, brake_torque: tuple[float, ...]) -> tuple[float, ...]:
        """Command this cycle's torques and run the model over one control period."""
        return lag_model_period(
            self._state,
            self._pending,
            self._clip(brake_torque),
            self._steps,
            self._delay_steps,
            self._decay,
            self._max_step,
        )

    def settle(self, brake_torque: tuple[float, ...]) -> None:
        """The driver brakes, not the controller (the modulator's failsafe): the caliper
        follows the driver's torque, so the model starts from it when control resumes."""
        s, held = self._state, self._clip(brake_torque)
        s[STATE.torque : STATE.torque + 4] = held
        s[STATE.target : STATE.target + 4] = held
        s[STATE.count] = 0.0
