"""The controller as an ECU: what its estimator makes of the wheel speeds and the inertial
sensor, what that costs against the bench's truth, and how it handles failing sensors."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
from test_cli import abs_hil

from abs_hil.core.kpi import ESTIMATION_MIN_SPEED_MPS
from abs_hil.nodes.loop import RunConfig, RunResult, simulate
from conftest import run, scenario
from plant_emulator.scenario import load_scenario, shipped_scenarios
from plant_emulator.sensors import SensorFault

#: Where the speed estimate holds within 2 % (p99) with SMC+NDOB.
ESTIMATED_SCENARIOS = (
    "high_mu",
    "low_mu",
    "mu_jump_high_low",
    "mu_jump_low_high",
    "split_mu",
    "checkerboard",
    "wet",
    "downhill_low_mu",
    "uphill_high_mu",
    "spare_tyre",
)
#: The sides of these roads differ: they run, as their YAML says, with select-low at the rear
#: (without it the independent rear wheels yaw the car round, truth inputs or not).
SELECT_LOW_SCENARIOS = ("split_mu", "checkerboard")


def summary(name: str, controller: str = "smc-ndob", actuator: str = "ideal", **kw: object) -> dict:
    cfg = RunConfig(controller=controller, actuator=actuator, select_low_rear=name in SELECT_LOW_SCENARIOS, **kw)
    return simulate(scenario(name), cfg).summary()


@pytest.mark.parametrize("name", ["high_mu", "low_mu"])
def test_estimated_smc_ndob_stops_within_one_percent_of_the_bound_without_a_lock(name: str) -> None:
    s = summary(name)
    assert s["inputs"] == "estimated" and s["bd_ratio"] <= 1.01 and not s["wheel_lock"]


@pytest.mark.parametrize("name", ["high_mu", "low_mu"])
def test_estimated_smc_ndob_with_hydraulics_stays_within_two_percent(name: str) -> None:
    s = summary(name, actuator="hydraulic")
    assert s["output"] == "valve" and s["bd_ratio"] <= 1.02 and not s["wheel_lock"]


def test_estimated_rule_based_with_hydraulics_stays_within_four_percent() -> None:
    s = summary("high_mu", "rule-based", "hydraulic")
    assert s["inputs"] == "estimated" and s["bd_ratio"] <= 1.04 and s["max_lock_s"] <= 0.150


@pytest.mark.parametrize("actuator", ["ideal", "hydraulic"])
@pytest.mark.parametrize("controller", ["smc-ndob", "rule-based"])
@pytest.mark.parametrize("name", shipped_scenarios())
def test_no_wheel_locks_longer_than_150_ms_on_any_shipped_scenario(name: str, controller: str, actuator: str) -> None:
    s = summary(name, controller, actuator)
    assert s["inputs"] == "estimated" and s["max_lock_s"] <= 0.150


@pytest.mark.parametrize("name", ESTIMATED_SCENARIOS)
def test_the_speed_estimate_is_within_two_percent_during_abs(name: str) -> None:
    speed = summary(name)["estimation"]["speed"]
    assert speed["samples"] > 500 and speed["rel_p99"] <= 0.02


@pytest.mark.parametrize("actuator", ["ideal", "hydraulic"])
@pytest.mark.parametrize("controller", ["smc-ndob", "rule-based"])
@pytest.mark.parametrize("name", [n for n in ESTIMATED_SCENARIOS if n not in ("spare_tyre", "checkerboard")])
def test_the_speed_estimate_holds_under_each_controller_and_actuator(name: str, controller: str, actuator: str) -> None:
    """The same wheels cycle differently under each law and modulator; the estimate holds.
    Left out, as docs/estimation.md says: the spare tyre (its tolerance is learned in the
    first cycle only, and the rule-based cycles read it up to 4.5 % off) and checkerboard
    (under the rule-based ABS the car yaws at up to 0.5 rad/s near the end of the stop and
    slides sideways, and no wheel measures its speed: 2.3 % off)."""
    speed = summary(name, controller, actuator)["estimation"]["speed"]
    assert speed["samples"] > 500 and speed["rel_p99"] <= 0.02


@pytest.mark.parametrize("name", ["high_mu", "low_mu"])
def test_the_wheel_load_estimate_is_within_five_percent(name: str) -> None:
    load = summary(name)["estimation"]["wheel_load"]
    assert load["samples"] > 2000 and load["rel_p99"] <= 0.05


@pytest.mark.parametrize("name", ["high_mu", "low_mu"])
def test_four_locked_wheels_do_not_drag_the_estimate_to_zero(name: str) -> None:
    """Controller none: every wheel reads 0 for most of the stop; the estimate follows the
    accelerometer, not the wheels."""
    r = run(name, "none")
    s = r.series
    moving = s["vx"] > ESTIMATION_MIN_SPEED_MPS
    locked = moving & (s["omega"] == 0.0).all(axis=1)
    assert locked.sum() > 0.8 * moving.sum()
    assert (np.abs(s["v_est"][locked] / s["vx"][locked] - 1.0) < 0.1).all()


def test_truth_inputs_are_named_and_estimate_nothing() -> None:
    truth = summary("high_mu", truth_inputs=True)
    assert truth["inputs"] == "truth inputs" and truth["estimation"] is None and truth["sensor_monitoring"] is None
    assert truth["bd_ratio"] <= summary("high_mu")["bd_ratio"]  # estimation costs, never pays


def test_simulate_says_which_inputs_on_the_command_line() -> None:
    p = abs_hil("simulate", "--scenario", "low_mu", "--truth-inputs", "--format", "json")
    assert p.returncode == 0 and json.loads(p.stdout)["inputs"] == "truth inputs"
    p = abs_hil("simulate", "--scenario", "low_mu")
    assert p.returncode == 0 and "inputs            estimated (p99 error: speed" in p.stdout


def faulted(
    *faults: SensorFault, controller: str = "smc-ndob", name: str = "high_mu", actuator: str = "ideal"
) -> RunResult:
    sc = scenario(name)
    sc = dataclasses.replace(sc, sensors=dataclasses.replace(sc.sensors, faults=faults))
    return simulate(sc, RunConfig(controller=controller, actuator=actuator))


@pytest.mark.parametrize(
    ("fault", "within_s"),
    [
        (SensorFault(1.0, "FL", "dropout"), 0.2),
        (SensorFault(1.0, "RR", "stuck"), 0.1),
        (SensorFault(1.0, "FR", "noisy", 10.0), 0.05),
    ],
)
def test_one_lost_wheel_sensor_is_found_and_abs_goes_on(fault: SensorFault, within_s: float) -> None:
    r = faulted(fault)
    s = r.summary()
    wheel = ("FL", "FR", "RL", "RR").index(fault.sensor)
    lost = s["sensor_monitoring"]["wheel_sensor_lost_at_s"]
    assert lost[wheel] is not None and fault.t_s <= lost[wheel] <= fault.t_s + within_s
    assert [at for i, at in enumerate(lost) if i != wheel] == [None] * 3
    # ABS goes on: the other wheels' commands stay below the driver's, and no wheel stays locked
    after = r.series["t"] > lost[wheel] + 0.1
    driver = np.asarray(r.scenario.driver_torque_nm)
    assert (r.series["command"][after] < driver - 1.0).any(axis=1).mean() > 0.9
    assert s["max_lock_s"] <= 0.150


FRONT_SENSOR_FAULTS = [SensorFault(1.0, "FL", "dropout"), SensorFault(1.0, "FR", "noisy", 10.0)]


@pytest.mark.parametrize("name", ["high_mu", "mu_jump_high_low"])
@pytest.mark.parametrize("fault", FRONT_SENSOR_FAULTS)
def test_one_lost_front_wheel_sensor_keeps_the_car_on_its_heading(fault: SensorFault, name: str) -> None:
    """The degraded mode (controllers/axles.py): braked with its partner's torque, the blind
    wheel does not lock, not even after the friction drops, and the car stays on its heading
    with the steering wheel held straight (it spun before: 324 deg)."""
    s = faulted(fault, name=name).summary()
    assert s["heading_deviation_deg"] <= 5.0 and s["bd_ratio"] <= 1.2 and not s["wheel_lock"]


@pytest.mark.parametrize("name", ["high_mu", "downhill_low_mu"])
@pytest.mark.parametrize("fault", FRONT_SENSOR_FAULTS)
def test_the_rule_based_abs_with_a_lost_front_sensor_does_not_spin_the_car(fault: SensorFault, name: str) -> None:
    """Its valves leave a pressure offset within their deadband across the axle, and the car
    drifts off its heading, but it does not spin (before the degraded mode: 294 deg on high_mu;
    a dropout on the downhill, found late as the grade hid the road's friction: 96 deg)."""
    s = faulted(fault, controller="rule-based", name=name, actuator="hydraulic").summary()
    assert s["heading_deviation_deg"] < 45.0 and s["bd_ratio"] <= 1.35 and s["max_lock_s"] <= 0.150


def test_two_lost_wheel_sensors_switch_abs_off_to_base_braking() -> None:
    r = faulted(SensorFault(1.0, "FL", "dropout"), SensorFault(1.0, "RL", "dropout"))
    lost = r.summary()["sensor_monitoring"]["wheel_sensor_lost_at_s"]
    assert lost[0] is not None and lost[2] is not None and lost[1] is None and lost[3] is None
    off = r.series["t"] > max(lost[0], lost[2]) + 0.002
    assert (r.series["command"][off] == np.asarray(r.scenario.driver_torque_nm)).all()


@pytest.mark.parametrize("size", [2.0, -2.0])
def test_an_accelerometer_bias_step_is_found_and_abs_holds(size: float) -> None:
    """Until it is found (about 0.6 s: the check is slow, so that an actuator lagging its
    command does not trip it) the step drives the speed estimate off (docs/estimation.md);
    then the wheels' own forces stand in for the accelerometer. No wheel locks, and the stop
    stays within 3 % of the bound."""
    s = faulted(SensorFault(1.0, "inertial", "bias_step", size)).summary()
    assert 1.0 < s["sensor_monitoring"]["inertial_fault_at_s"] < 2.0
    assert not s["wheel_lock"] and s["bd_ratio"] <= 1.03


@pytest.mark.parametrize("actuator", ["ideal", "lag", "hydraulic"])
def test_a_laden_car_keeps_its_accelerometer_believed(actuator: str) -> None:
    """1500 kg against the ECU's nominal 1100: the wheels take 36 % more force for the same
    deceleration, which the inertial check read as a faulty accelerometer (found at 0.4-0.5 s,
    the speed estimate then 46-99 % off, p99) before it learned the scale over the first
    braking (estimation.MASS_LEARN_S)."""
    sc = load_scenario("high_mu", {"vehicle.mass_kg": 1500.0})
    s = simulate(sc, RunConfig(actuator=actuator)).summary()
    assert s["sensor_monitoring"]["inertial_fault_at_s"] is None
    assert s["estimation"]["speed"]["rel_p99"] < 0.02


@pytest.mark.parametrize("size", [2.0, -2.0])
def test_an_accelerometer_bias_step_on_a_laden_car_is_found(size: float) -> None:
    sc = load_scenario("high_mu", {"vehicle.mass_kg": 1500.0})
    sc = dataclasses.replace(
        sc, sensors=dataclasses.replace(sc.sensors, faults=(SensorFault(1.0, "inertial", "bias_step", size),))
    )
    s = simulate(sc, RunConfig()).summary()
    assert 1.0 < s["sensor_monitoring"]["inertial_fault_at_s"] < 2.0
    assert not s["wheel_lock"] and s["bd_ratio"] <= 1.03


def test_a_clean_stop_finds_no_sensor_faulty_on_any_shipped_scenario() -> None:
    for name in shipped_scenarios():
        monitoring = summary(name)["sensor_monitoring"]
        assert monitoring["wheel_sensor_lost_at_s"] == [None] * 4 and monitoring["inertial_fault_at_s"] is None, name
