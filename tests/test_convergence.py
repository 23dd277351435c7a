"""Halving the plant step changes BD by less than 0.1 % at the default fidelity."""

from __future__ import annotations

import pytest

from conftest import run
from plant_emulator.plant import DEFAULT_PLANT_STEP_S


@pytest.mark.parametrize("controller", ["none", "smc", "smc-ndob"])
def test_halving_the_plant_step(scenario_name: str, controller: str) -> None:
    coarse = run(scenario_name, controller).kpis.bd_m
    fine = run(scenario_name, controller, plant_step_s=DEFAULT_PLANT_STEP_S / 2).kpis.bd_m
    assert abs(fine - coarse) / fine < 1e-3


def test_halving_the_plant_step_with_the_lag_actuator_without_abs(scenario_name: str) -> None:
    coarse = run(scenario_name, "none", actuator="lag").kpis.bd_m
    fine = run(scenario_name, "none", actuator="lag", plant_step_s=DEFAULT_PLANT_STEP_S / 2).kpis.bd_m
    assert abs(fine - coarse) / fine < 1e-3
