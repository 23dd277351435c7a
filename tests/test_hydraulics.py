"""Brake hydraulics, valve output, the rule-based ABS, road profiles and the regulation
scenarios: closed forms first, then what the issue says must hold."""

from __future__ import annotations

import functools
import math
import random
import threading
from dataclasses import replace
from pathlib import Path

import pytest

from abs_hil.controllers import make_controller
from abs_hil.controllers.params import load_params
from abs_hil.controllers.rule_based import RuleParams, rule_vector, valve_rule
from abs_hil.core import hydraulics as hy
from abs_hil.core.actuators import ActuatorParams, HydraulicActuator
from abs_hil.nodes.controller_node import ServiceConfig
from abs_hil.nodes.loop import RunConfig, controller_config, default_gains, simulate
from abs_hil.nodes.plant_node import PlantNodeConfig
from abs_hil.tools.runner import run_in_process
from plant_emulator.bounds import bd_min, peak_braking_force, speed_after
from plant_emulator.scenario import ScenarioError, load_scenario

P = ActuatorParams()
RULE_YAML = Path(__file__).resolve().parents[1] / "abs_hil" / "controllers" / "rule_based.yaml"
DRIVER = (2500.0, 2500.0, 1500.0, 1500.0)


@functools.cache
def run(
    scenario: str, controller: str, actuator: str = "hydraulic", select_low: bool = False, truth_inputs: bool = False
) -> dict:
    cfg = RunConfig(controller=controller, actuator=actuator, select_low_rear=select_low, truth_inputs=truth_inputs)
    return simulate(load_scenario(scenario), cfg).summary()


# --- the hydraulics' closed forms ---------------------------------------------------------


def test_orifice_pressure_is_the_exact_solution_and_never_overshoots() -> None:
    c, comp, p_source = P.inlet_flow_coeff, P.caliper_compliance_front_cm3_per_bar, 125.0
    t_full = 2.0 * comp * math.sqrt(p_source) / c  # sqrt(p_s - p) falls linearly to 0
    p, h = 0.0, 1e-6
    for _ in range(int(0.05 / h)):  # fine explicit integration of C dp/dt = c sqrt(p_s - p)
        p += h * hy.orifice_flow(c, p_source - p) / comp
    assert hy.pressure_through_orifice(0.0, p_source, c, comp, 0.05) == pytest.approx(p, rel=2e-4)
    assert hy.pressure_through_orifice(0.0, p_source, c, comp, t_full * 1.5) == p_source
    assert hy.pressure_through_orifice(100.0, 2.0, c, comp, 1.0) == 2.0  # dumping stops at the source
    assert 0.15 < t_full < 0.25  # about 1200 bar/s into an empty caliper: a typical ABS build-up


def actuator() -> HydraulicActuator:
    return HydraulicActuator(P, DRIVER)


def advance(a: HydraulicActuator, t0: float, seconds: float, h: float = 0.0005) -> float:
    for k in range(round(seconds / h)):
        a.advance(t0 + k * h, h)
    return t0 + seconds


def test_apply_reaches_the_master_pressure_and_torque_is_gain_times_pressure() -> None:
    a = actuator()
    advance(a, 0.0, 0.5)
    assert a.pressure == pytest.approx([125.0] * 4)
    assert a.torque == pytest.approx(list(DRIVER))


def test_hold_keeps_dump_empties_into_the_accumulator_and_volume_is_conserved() -> None:
    a = actuator()
    t = advance(a, 0.0, 0.5)
    a.command_valves(t, (hy.HOLD,) * 4)
    t = advance(a, t, 0.1)
    assert a.pressure == pytest.approx([125.0] * 4)
    a.command_valves(t, (hy.DUMP, hy.HOLD, hy.HOLD, hy.HOLD))
    t1 = advance(a, t, 0.004)  # 2 ms switching delay, then 2 ms of dumping
    dumped = P.caliper_compliance_front_cm3_per_bar * (125.0 - a.pressure[0])
    pumped = P.pump_flow_cm3_per_s * 0.002  # the pump runs while there is fluid to pump
    assert a.accumulator_cm3[0] == pytest.approx(dumped - pumped, abs=1e-9)
    assert dumped > pumped and a.pressure[1:] == pytest.approx([125.0] * 3)
    advance(a, t1, 0.3)
    assert a.pressure[0] < 5.0  # down to about the accumulator's pressure


def test_a_full_accumulator_takes_no_more_and_the_pump_drains_it() -> None:
    params = ActuatorParams(pump_flow_cm3_per_s=0.0, accumulator_capacity_cm3=1.0)
    a = HydraulicActuator(params, DRIVER)
    t = advance(a, 0.0, 0.5)
    a.command_valves(t, (hy.DUMP, hy.HOLD, hy.HOLD, hy.HOLD))
    advance(a, t, 0.5)
    assert a.accumulator_cm3[0] == pytest.approx(1.0)
    assert a.pressure[0] == pytest.approx(125.0 - 1.0 / params.caliper_compliance_front_cm3_per_bar)
    pumped = HydraulicActuator(ActuatorParams(accumulator_capacity_cm3=1.0), DRIVER)
    t = advance(pumped, 0.0, 0.5)
    pumped.command_valves(t, (hy.DUMP, hy.HOLD, hy.HOLD, hy.HOLD))
    advance(pumped, t, 0.5)
    assert pumped.pressure[0] < 5.0  # the return pump made room


def test_switching_delay_and_minimum_on_time() -> None:
    a = actuator()
    t = advance(a, 0.0, 0.3)
    a.command_valves(t, (hy.HOLD,) * 4)
    advance(a, t, 0.0015)
    assert a.modes == [hy.APPLY] * 4  # not yet: 2 ms delay
    t = advance(a, t + 0.0015, 0.001)
    assert a.modes == [hy.HOLD] * 4
    a.command_valves(t, (hy.DUMP,) * 4)
    a.command_valves(t + 0.0005, (hy.APPLY,) * 4)  # back within the minimum on-time
    t2 = advance(a, t, 0.003)
    assert a.modes == [hy.HOLD] * 4  # the dump request was superseded; hold lasts >= 4 ms
    advance(a, t2, 0.004)
    assert a.modes == [hy.APPLY] * 4
    assert a.switches == 8


@pytest.mark.parametrize("n", [2, 7])
def test_steps_in_one_call_are_the_steps_one_by_one(n: int) -> None:
    rng = random.Random(n)
    one_by_one, batched = actuator(), actuator()
    t_one = t_batched = 0.0
    h = 0.001 / n
    for cycle in range(1500):  # 1.5 s of random requests, one per 1 ms cycle, often repeated
        if cycle % rng.choice((1, 3, 9)) == 0:
            modes = tuple(rng.choice((hy.APPLY, hy.HOLD, hy.DUMP)) for _ in range(4))
        one_by_one.command_valves(t_one, modes)
        batched.command_valves(t_batched, modes)
        for _ in range(n):
            one_by_one.advance(t_one, h)
            t_one += h
        t_batched = batched.advance_steps(t_batched, h, n)
        assert t_batched == t_one and batched.modes == one_by_one.modes
        assert batched.pressure.tolist() == one_by_one.pressure.tolist()
    assert batched.switches == one_by_one.switches > 100
    assert batched.accumulator_cm3.tolist() == one_by_one.accumulator_cm3.tolist()


def test_a_torque_command_to_the_hydraulic_actuator_is_refused() -> None:
    with pytest.raises(ValueError, match="valve modes"):
        actuator().command(0.0, DRIVER)


# --- the valve output and the rule-based controller ---------------------------------------


def test_the_valve_output_estimate_tracks_the_plant_it_never_reads() -> None:
    from plant_emulator.plant import Plant

    sc = load_scenario("high_mu")
    cfg = RunConfig(controller="smc-ndob", actuator="hydraulic")
    ctrl = make_controller("smc-ndob", controller_config(cfg, default_gains(sc, "smc-ndob")), "valve")
    plant = Plant(sc, "hydraulic")
    worst = 0.0
    from abs_hil.nodes.loop import measurement

    for _ in range(1500):
        out = plant.outputs()
        cmd = ctrl.step(measurement(out, plant.read_sensors(out, 0.001)))
        plant.command_valves(cmd.valve_modes)
        plant.advance(0.001)
        worst = max(
            worst, max(abs(x - y) for x, y in zip(ctrl.pressure.pressure, plant.actuator.pressure, strict=True))
        )
    assert worst < 1e-6  # same nominal modulator, same modes: the estimate is exact


def test_rule_parameters_come_from_one_yaml_and_bad_ones_are_one_line(tmp_path: Path) -> None:
    params = load_params(RuleParams, RULE_YAML)
    assert params == RuleParams()  # the shipped YAML states the defaults
    assert 0.0 < params.slip_hold < params.slip_dump < 0.3
    rules = rule_vector(params, controller_config(RunConfig(), (0.0, 0.0)))
    assert valve_rule(params.slip_dump + 0.01, 0.0, rules) == hy.DUMP
    assert valve_rule(params.slip_dump + 0.01, params.reaccel_threshold_mps2 + 1.0, rules) == hy.HOLD  # recovering
    assert valve_rule(0.99, 9.81, rules) == hy.DUMP  # locked: its relative acceleration is the car's deceleration
    assert valve_rule((params.slip_hold + params.slip_dump) / 2, 0.0, rules) == hy.HOLD
    assert valve_rule(0.02, 0.0, rules) == hy.APPLY
    assert valve_rule(params.slip_hold + 0.01, params.decel_threshold_mps2 - 1.0, rules) == hy.DUMP  # -a
    assert valve_rule(0.02, params.accel_threshold_mps2 + 1.0, rules) == hy.HOLD  # +a
    bad = tmp_path / "bad.yaml"
    bad.write_text("slip_hold: 0.1\nslip_dmp: 0.2\n")
    with pytest.raises(ValueError, match="slip_dmp: unknown key") as exc:
        load_params(RuleParams, bad)
    assert "\n" not in str(exc.value)


# --- what must hold ------------------------------------------------------------------------


def test_rule_based_with_the_hydraulic_actuator_on_high_mu() -> None:
    """The rule-based design on the modulator, judged on the truth (the paper's setting; with
    its own estimate it loses 0.4 % more, docs/estimation.md)."""
    r = run("high_mu", "rule-based", truth_inputs=True)
    assert r["bd_ratio"] <= 1.04
    assert r["max_lock_s"] <= 0.150
    assert 10.0 < r["valve_switches_per_s"] < 250.0  # 4 ms minimum on-time: at most 250


@pytest.mark.parametrize("scenario", ["high_mu", "low_mu"])
def test_smc_ndob_with_valve_output_and_hydraulics(scenario: str) -> None:
    r = run(scenario, "smc-ndob")
    assert r["output"] == "valve" and r["bd_ratio"] <= 1.02 and not r["wheel_lock"]


@pytest.mark.parametrize("controller", ["smc-ndob", "rule-based"])
def test_split_mu_with_the_heading_holding_driver(controller: str) -> None:
    r = run("split_mu", controller, select_low=True)
    assert r["heading_deviation_deg"] < 5.0
    assert r["reached_exit"]
    none = run("split_mu", "none")
    assert none["heading_deviation_deg"] > 30.0  # reported: locked wheels spin the car


@pytest.mark.parametrize("controller", ["smc-ndob", "rule-based"])
def test_after_a_mu_jump_no_wheel_stays_locked(controller: str) -> None:
    r = run("mu_jump_high_low", controller)
    assert r["max_lock_s"] < 0.2 and r["reached_exit"]
    assert r["bd_ratio"] < 1.1  # against the jump's own bound


@pytest.mark.slow
def test_the_jump_bound_is_the_piecewise_closed_form() -> None:
    sc = load_scenario("mu_jump_high_low")
    high, low = load_scenario("high_mu"), load_scenario("low_mu")
    params, v0, ve = sc.vehicle, sc.initial_speed_mps, sc.exit_speed_mps
    # numerically: m v dv/dx = -F(x) - k v^2, with each wheel's force switching at its own crossing
    k = 0.5 * params.air_density_kgm3 * params.drag_area_m2
    x, v, dx = 0.0, v0, 1e-4
    while v > ve:
        force = peak_braking_force(sc, sc.road.mu(x))
        v = math.sqrt(max(v * v - 2.0 * dx * (force + k * v * v) / params.mass_kg, 0.0))
        x += dx
    assert bd_min(sc) == pytest.approx(x, rel=1e-3)
    assert peak_braking_force(sc, (1.0,) * 4) == pytest.approx(peak_braking_force(high))
    assert peak_braking_force(sc, (0.3,) * 4) == pytest.approx(peak_braking_force(low))
    assert speed_after(params, 0.0, 10.0, 0.0) == 10.0


def test_wheels_meet_a_mu_jump_at_their_own_axle() -> None:
    sc = load_scenario("mu_jump_high_low")
    lf, lr = sc.vehicle.lf_m, sc.vehicle.lr_m
    assert sc.road.mu(30.0 - lf - 0.01) == (1.0, 1.0, 1.0, 1.0)
    assert sc.road.mu(30.0 - lf + 0.01) == (0.3, 0.3, 1.0, 1.0)
    assert sc.road.mu(30.0 + lr + 0.01) == (0.3,) * 4
    board = load_scenario("checkerboard")
    assert board.road.mu(5.0 - lf)[:2] == (1.0, 0.3) and board.road.mu(15.0 - lf)[:2] == (0.3, 1.0)


@pytest.mark.parametrize(
    ("road", "where"),
    [
        ("{mu: [[1, 1.0], [30, 0.3]]}", "road.mu[0]"),
        ("{mu: [[0, 1.0], [0, 0.3]]}", "road.mu[1]"),
        ("{mu: [[0, 1.0], [30, -0.3]]}", "road.mu[1]"),
        ("{mu: [[0, 1.0, 2]]}", "road.mu[0]"),
        ("{mu: []}", "road.mu"),
    ],
)
def test_bad_mu_profiles_are_one_line(tmp_path: Path, road: str, where: str) -> None:
    path = tmp_path / "s.yaml"
    path.write_text(
        f"name: s\ninitial_speed_kmh: 50\nexit_speed_kmh: 5\nroad: {road}\n"
        "driver: {brake_torque_front_nm: 2500, brake_torque_rear_nm: 1500}\n"
    )
    with pytest.raises(ScenarioError, match=where.replace("[", r"\[").replace("]", r"\]")) as exc:
        load_scenario(str(path))
    assert "\n" not in str(exc.value)


def test_hydraulic_stops_converge() -> None:
    """The physics' convergence, with the truth inputs: an estimator's discrete decisions (a
    probe now or a cycle later) are no integration error. Nor are a threshold law's: the
    rule-based ABS's stops scatter by up to 0.5 % between any two plant steps (0.5 ms down to
    62.5 us, before its re-acceleration rule too), as a switching law's do; base braking
    (controller none) shows the modulator's own convergence."""
    for scenario, controller in (("high_mu", "smc-ndob"), ("low_mu", "smc-ndob"), ("low_mu", "none")):
        cfg = RunConfig(controller=controller, actuator="hydraulic", truth_inputs=True)
        coarse = simulate(load_scenario(scenario), cfg)
        fine = simulate(load_scenario(scenario), replace(cfg, plant_step_s=0.00025))
        assert fine.kpis.bd_m == pytest.approx(coarse.kpis.bd_m, rel=1e-3)


@pytest.mark.parametrize("algo", ["smc-ndob", "rule-based"])
def test_valve_commands_over_the_bus_equal_the_quantised_offline_loop(algo: str) -> None:
    sc = load_scenario("high_mu")
    cfg = RunConfig(controller=algo, actuator="hydraulic", quantise=True)
    ccfg = controller_config(cfg, default_gains(sc, algo))
    outcome = run_in_process(
        sc,
        ServiceConfig(algo=algo, controller=ccfg, output="valve"),
        PlantNodeConfig(actuator="hydraulic"),
        threading.Event(),
    )
    assert outcome.ok
    offline = simulate(sc, cfg).summary()
    for key in ("bd_m", "ise", "wheel_lock", "valve_switches_per_s"):
        assert outcome.summary[key] == offline[key], key
    assert outcome.summary["plant"]["wrong_output_commands"] == 0
