"""The estimator behind a lossy link, as the CAN service feeds it: a wheel-speed frame lost
and its last value held, a whole sensor cycle lost, the plant's modulator in its failsafe
(base braking), the first cycles of a stop lost. None of them is a sensor fault, and none may
cost the stop more than the loss itself does. The loop is the offline one with the link's
effects put in between, so the figures are exact and repeat on any host."""

from __future__ import annotations

import math
from dataclasses import dataclass

import pytest

from abs_hil.contract.messages import Measurement
from abs_hil.controllers import ControllerConfig, make_controller
from abs_hil.controllers.estimation import VehicleEstimator
from abs_hil.nodes.loop import (
    Recorder,
    RunConfig,
    RunResult,
    apply_and_advance,
    controller_config,
    default_gains,
    measurement,
    result_from,
)
from conftest import scenario
from plant_emulator.bounds import bd_min, locked_wheel_distance
from plant_emulator.plant import Plant

PERIOD_S = 0.005  # the fault campaign's 200 Hz


@dataclass(frozen=True)
class Link:
    """What the link does: every ``hold_every``-th cycle the rear wheel frame is lost (its
    last value held), every ``drop_every``-th cycle is lost whole (no command: the plant keeps
    the last one), between ``bypass`` the plant brakes on the driver's demand, and the first
    ``first_lost`` cycles never arrive."""

    hold_every: int = 0
    drop_every: int = 0
    bypass: tuple[float, float] = (-1.0, -1.0)
    first_lost: int = 0
    late_every: int = 0  # every late_every-th command comes too late: the plant keeps the last one
    tell_bypass: bool = True  # the service passes on the plant's base_braking state


def lossy_stop(name: str, link: Link, truth_inputs: bool = False) -> tuple[RunResult, dict | None]:
    sc = scenario(name)
    cfg = RunConfig(control_period_s=PERIOD_S, truth_inputs=truth_inputs)
    controller = make_controller("smc-ndob", controller_config(cfg, default_gains(sc, "smc-ndob")), "torque")
    plant, recorder = Plant(sc, cfg.actuator, cfg.plant_step_s), Recorder()
    command, previous, k = None, None, 0
    for step in range(int(sc.max_time_s / PERIOD_S)):
        out = plant.outputs()
        m = measurement(out, plant.read_sensors(out, PERIOD_S))
        bypassed = link.bypass[0] <= out.t < link.bypass[1]
        lost = step < link.first_lost or (link.drop_every and step % link.drop_every == link.drop_every - 1)
        if not lost:
            ecu_t = (step - link.first_lost) * PERIOD_S  # the ECU's clock starts at its first cycle
            m = m._replace(t=ecu_t)
            if link.hold_every and previous is not None and k % link.hold_every == link.hold_every - 1:
                omega = (*m.omega[:2], *previous.omega[2:])
                m = m._replace(omega=omega, held=0b1100)
            controller.actuator_bypassed = bypassed and link.tell_bypass
            fresh = controller.step(m)
            late = link.late_every and k % link.late_every == link.late_every - 1
            command = command if late and command is not None else fresh
            previous, k = m, k + 1
        recorder.add(out, command.brake_torque if command else (0.0,) * 4, controller.estimate)
        if plant.stopped:
            break
        apply_and_advance(plant, None if bypassed or command is None else command, PERIOD_S)
    result = result_from(sc, cfg, None, recorder.series(), 0.0)
    return result, controller.estimator.diagnostics()


def clean(diagnostics: dict) -> bool:
    return diagnostics["wheel_sensor_lost_at_s"] == [None] * 4 and diagnostics["inertial_fault_at_s"] is None


def test_held_wheel_readings_are_no_sensor_fault() -> None:
    result, diagnostics = lossy_stop("high_mu", Link(hold_every=5))
    assert clean(diagnostics), diagnostics
    assert result.summary()["bd_ratio"] <= lossy_stop("high_mu", Link())[0].summary()["bd_ratio"] + 0.01


@pytest.mark.parametrize("name", ["high_mu", "low_mu"])
def test_lost_cycles_are_predicted_through_and_are_no_fault(name: str) -> None:
    """A cycle in four lost (no command either: the plant keeps the last one): no sensor is
    found faulty and the stop is still better than base braking."""
    result, diagnostics = lossy_stop(name, Link(drop_every=4))
    assert clean(diagnostics), diagnostics
    sc = scenario(name)
    assert result.summary()["bd_ratio"] < locked_wheel_distance(sc) / bd_min(sc)


@pytest.mark.parametrize("name", ["high_mu", "low_mu"])
def test_late_commands_the_plant_did_not_apply_are_no_sensor_fault(name: str) -> None:
    """Every seventh command too late (the plant keeps the one before): the wheels then move
    as the older command makes them, which the monitoring must allow for."""
    _, diagnostics = lossy_stop(name, Link(late_every=7))
    assert clean(diagnostics), diagnostics


@pytest.mark.parametrize("name", ["high_mu", "low_mu"])
def test_the_modulator_in_its_failsafe_is_no_sensor_fault(name: str) -> None:
    """A second of base braking (the wheels lock under the driver's torque while the ECU's
    commands do nothing): the monitoring judges the wheels against what brakes them."""
    _, diagnostics = lossy_stop(name, Link(bypass=(0.5, 1.5)))
    assert clean(diagnostics), diagnostics


@pytest.mark.parametrize("seen", [True, False])
def test_a_start_while_braking_releases_the_rear_wheels_if_the_stop_was_seen_to_begin(seen: bool) -> None:
    """An ECU that saw the stop begin (its first cycles lost) releases the rear wheels only;
    one restarted mid-stop knows nothing and releases all four (a blind start)."""
    estimator = VehicleEstimator(ControllerConfig(control_period_s=PERIOD_S))
    estimator.run_start_seen = seen
    estimator.reset()
    braking = Measurement(0.0, (88.0, 88.0, 95.0, 95.0), (-6.0, 0.0), 0.0, (2000.0,) * 4)
    estimator.update(braking, (2000.0,) * 4)
    assert estimator.caps == ((math.inf, math.inf, 0.0, 0.0) if seen else (0.0,) * 4)


@pytest.mark.parametrize("first_lost", [1, 2, 3])
def test_a_stop_whose_first_cycles_are_lost_is_no_fault_and_beats_base_braking(first_lost: int) -> None:
    result, diagnostics = lossy_stop("high_mu", Link(first_lost=first_lost))
    assert clean(diagnostics), diagnostics
    sc = scenario("high_mu")
    assert result.summary()["bd_ratio"] < locked_wheel_distance(sc) / bd_min(sc)
