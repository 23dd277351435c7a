"""The controller's model of its lag actuator is the plant's actuator, to the bit, fed the
same commands: what the estimator and the observer see is what the caliper delivers."""

from __future__ import annotations

import numpy as np
import pytest

from abs_hil.controllers.torque_model import TorqueEstimate
from abs_hil.core.actuators import ActuatorParams, LagActuator


@pytest.mark.parametrize("period_s", [0.001, 0.002, 0.005])
@pytest.mark.parametrize("delay_s", [0.0, 0.002, 0.0035])
def test_the_model_delivers_what_the_plants_lag_actuator_delivers(period_s: float, delay_s: float) -> None:
    params = ActuatorParams(delay_s=delay_s)
    model, plant = TorqueEstimate(params, period_s), LagActuator(params)
    steps = round(period_s / 0.0005)
    h = period_s / steps
    rng = np.random.default_rng(7)
    t = 0.0
    for _ in range(400):
        command = tuple(float(x) for x in rng.choice([0.0, 900.0, 2500.0, 5000.0, -10.0], 4))  # a switching law
        plant.command(t, command)
        delivered = [0.0] * 4
        for _ in range(steps):
            applied = plant.advance(t, h)
            delivered = [d + a for d, a in zip(delivered, applied, strict=True)]
            t += h
        assert model.advance(command) == pytest.approx(tuple(d / steps for d in delivered), rel=1e-12, abs=1e-9)


def test_a_settled_model_resumes_from_the_drivers_torque_with_nothing_pending() -> None:
    model = TorqueEstimate(ActuatorParams(), 0.001)
    for _ in range(10):
        model.advance((4000.0,) * 4)
    model.settle((2500.0, 2500.0, 1500.0, 1500.0))
    # the commands in the delay are gone: the caliper holds the driver's torque until a new one comes due
    assert model.advance((0.0,) * 4) == (2500.0, 2500.0, 1500.0, 1500.0)
    assert model.advance((0.0,) * 4) == (2500.0, 2500.0, 1500.0, 1500.0)
    assert model.advance((0.0,) * 4)[0] < 2500.0
