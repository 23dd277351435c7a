"""Shared fixtures: scenarios and cached offline runs (each run is deterministic)."""

from __future__ import annotations

from functools import cache

import pytest

from abs_hil.nodes.loop import RunConfig, RunResult, simulate
from plant_emulator.scenario import Scenario, load_scenario


def pytest_sessionstart(session: pytest.Session) -> None:
    """Compile the numba kernels (or load them from its cache) once, before any test starts
    nodes as processes: compiling takes seconds, and nodes compiling at once would spend
    them inside a timed start-up."""
    for controller, actuator in (("smc-ndob", "ideal"), ("smc", "lag"), ("rule-based", "hydraulic")):
        simulate(load_scenario("high_mu"), RunConfig(controller=controller, actuator=actuator))
    simulate(load_scenario("high_mu"), RunConfig(actuator="hydraulic", output="valve"))


class HandClock:
    """Stands in for a node module's ``time``: its monotonic, wall and performance clocks read ``now``,
    which only a test (or a scripted bus) moves, so timing rules are stated exactly."""

    def __init__(self, now: float) -> None:
        self.now = now

    def monotonic(self) -> float:
        return self.now

    def time(self) -> float:
        return self.now

    def perf_counter(self) -> float:
        return self.now


@cache
def scenario(name: str) -> Scenario:
    return load_scenario(name)


@cache
def run(
    name: str,
    controller: str,
    actuator: str = "ideal",
    gains: tuple[float, float] | None = None,
    plant_step_s: float | None = None,
    tire_model_error: float = 0.0,
    truth_inputs: bool = False,
) -> RunResult:
    """One offline stop, computed once per session."""
    cfg = RunConfig(
        controller=controller,
        actuator=actuator,
        gains=gains,
        tire_model_error=tire_model_error,
        truth_inputs=truth_inputs,
    )
    if plant_step_s is not None:
        cfg = RunConfig(**{**cfg.__dict__, "plant_step_s": plant_step_s})
    return simulate(scenario(name), cfg)


@pytest.fixture(params=["high_mu", "low_mu"])
def scenario_name(request: pytest.FixtureRequest) -> str:
    return request.param
