"""Vehicle physics against closed forms: bounds, locked-wheel stops, coasting, symmetry."""

from __future__ import annotations

import math
from dataclasses import replace

import pytest

from conftest import run, scenario
from plant_emulator import vehicle
from plant_emulator.bounds import bd_min, coast_speed, locked_wheel_distance
from plant_emulator.plant import Plant
from plant_emulator.vehicle import GRAVITY, VehicleParams, wheel_loads


def test_static_loads_and_transfer_conserve_weight() -> None:
    p = VehicleParams()
    for ax, ay in ((0.0, 0.0), (-9.0, 0.0), (-5.0, 3.0)):
        assert sum(wheel_loads(p, ax, ay)) == pytest.approx(p.mass_kg * GRAVITY)
    front, _, rear, _ = wheel_loads(p, -9.0, 0.0)
    assert front - rear == pytest.approx(p.mass_kg * 9.0 * p.cg_height_m / p.wheelbase_m)


@pytest.mark.parametrize(("name", "expected"), [("high_mu", 70.41), ("low_mu", 22.24)])
def test_bound_without_drag_matches_spec_notes(name: str, expected: float) -> None:
    sc = scenario(name)
    no_drag = replace(sc, vehicle=sc.vehicle._replace(drag_area_m2=0.0))
    assert bd_min(no_drag) == pytest.approx(expected, abs=0.005)


def test_drag_shortens_the_bound() -> None:
    sc = scenario("high_mu")
    assert bd_min(sc) < bd_min(replace(sc, vehicle=sc.vehicle._replace(drag_area_m2=0.0)))


def test_locked_wheel_stop_matches_closed_form(scenario_name: str) -> None:
    result = run(scenario_name, "none")
    assert result.kpis.wheel_lock
    assert result.kpis.bd_m == pytest.approx(locked_wheel_distance(scenario(scenario_name)), rel=0.01)


def test_locked_wheel_numbers_of_spec_notes() -> None:
    for name, lo, hi in (("high_mu", 76.0, 77.0), ("low_mu", 24.2, 24.4)):
        sc = scenario(name)
        no_drag = replace(sc, vehicle=sc.vehicle._replace(drag_area_m2=0.0, cg_height_m=0.0))
        assert lo <= locked_wheel_distance(no_drag) <= hi


def test_no_controller_beats_the_bound(scenario_name: str) -> None:
    for controller in ("none", "smc", "smc-ndob"):
        assert run(scenario_name, controller).kpis.bd_m > run(scenario_name, controller).bd_min_m


def test_coast_loses_speed_only_through_the_resistances() -> None:
    sc = scenario("high_mu")
    coasting = replace(sc, driver_torque_nm=(0.0,) * 4)
    plant = Plant(coasting)
    plant.command((0.0,) * 4)
    for _ in range(5):
        plant.advance(1.0)
    v = plant.state.vx
    assert v == pytest.approx(coast_speed(sc.vehicle, sc.initial_speed_mps, plant.state.t), rel=2e-4)
    assert v < sc.initial_speed_mps
    frictionless = replace(coasting, vehicle=sc.vehicle._replace(rolling_resistance=0.0, drag_area_m2=0.0))
    plant = Plant(frictionless)
    plant.command((0.0,) * 4)
    plant.advance(2.0)
    assert plant.state.vx == pytest.approx(sc.initial_speed_mps, rel=1e-9)


def test_straight_braking_stays_straight() -> None:
    """A symmetric car under symmetric control (the truth inputs: no probe releases one rear
    wheel) brakes without a trace of yaw."""
    s = run("high_mu", "smc-ndob", truth_inputs=True).series
    assert abs(s["psi"]).max() < 1e-9
    assert abs(s["yaw_rate"]).max() < 1e-9


def test_steering_turns_the_vehicle_left() -> None:
    p = VehicleParams()
    state = vehicle.initial_state(p, 20.0)
    for _ in range(2000):
        state = vehicle.step(state, p, (0.0,) * 4, (1.0,) * 4, 0.0, math.radians(2.0), 0.0005)
    assert state.r > 0.0 and state.psi > 0.0 and state.y > 0.0


def test_locked_wheel_stays_locked_and_never_turns_backwards() -> None:
    s = run("low_mu", "none").series
    assert (s["omega"] >= 0.0).all()
    assert (s["omega"][-100:] == 0.0).all()
