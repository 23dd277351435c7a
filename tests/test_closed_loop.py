"""The paper's controllers in the offline loop: bound, lock, and what the observer buys."""

from __future__ import annotations

import pytest

from conftest import run, scenario


def low_gains(name: str) -> tuple[float, float]:
    return scenario(name).gains["smc-ndob"]


def test_ndob_stops_within_half_a_percent_of_the_bound(scenario_name: str) -> None:
    r = run(scenario_name, "smc-ndob")
    assert r.kpis.reached_exit
    assert r.kpis.bd_m <= 1.005 * r.bd_min_m
    assert not r.kpis.wheel_lock


def test_ndob_lowers_iaca_and_ise_on_high_mu() -> None:
    smc, ndob = run("high_mu", "smc"), run("high_mu", "smc-ndob")
    assert ndob.kpis.iaca_nm <= 0.75 * smc.kpis.iaca_nm
    assert ndob.kpis.ise <= 0.70 * smc.kpis.ise


def test_ndob_lowers_ise_on_low_mu_where_smc_loses_sliding() -> None:
    """mu 0.3 unknown to the controller: the mu = 1 model overestimates the tire by ~0.7 r D,
    more than K J omega_v below ~30 km/h, so SMC at the paper's gains locks its wheels."""
    smc, ndob = run("low_mu", "smc"), run("low_mu", "smc-ndob")
    assert smc.kpis.wheel_lock and not ndob.kpis.wheel_lock
    assert ndob.kpis.ise <= 0.70 * smc.kpis.ise
    assert ndob.kpis.bd_m < smc.kpis.bd_m


def test_ndob_lowers_iaca_and_ise_on_low_mu_with_a_matched_model() -> None:
    """With the nominal tire scaled to the road (the paper's setting) SMC tracks, and the
    comparison of actuator wear is a fair one."""
    smc = run("low_mu", "smc", tire_model_error=-0.7)
    ndob = run("low_mu", "smc-ndob", tire_model_error=-0.7)
    assert not smc.kpis.wheel_lock and not ndob.kpis.wheel_lock
    assert ndob.kpis.iaca_nm <= 0.75 * smc.kpis.iaca_nm
    assert ndob.kpis.ise <= 0.70 * smc.kpis.ise


@pytest.mark.parametrize("error", [0.15, -0.15])
def test_observer_not_only_the_low_gain_earns_its_keep(error: float) -> None:
    gains = low_gains("high_mu")
    smc_low = run("high_mu", "smc", gains=gains, tire_model_error=error)
    ndob = run("high_mu", "smc-ndob", tire_model_error=error)
    assert smc_low.kpis.ise > ndob.kpis.ise
    assert ndob.kpis.bd_m <= 1.005 * ndob.bd_min_m and not ndob.kpis.wheel_lock


def test_smc_at_low_gains_locks_on_low_mu() -> None:
    r = run("low_mu", "smc", gains=low_gains("low_mu"))
    assert r.kpis.wheel_lock


def test_commands_stay_within_driver_demand_and_actuator() -> None:
    sc = scenario("high_mu")
    for controller in ("smc", "smc-ndob"):
        s = run("high_mu", controller).series
        assert (s["command"] >= 0.0).all()
        assert (s["command"] <= sc.actuator.max_torque_nm).all()  # T_b = clip(T_bc + T_dob, 0, T_max)
        for w in range(4):
            assert s["command"][:, w].max() <= sc.driver_torque_nm[w] + 1e-9


def test_lag_actuator_smc_iaca_is_the_papers_order() -> None:
    """docs/physics.md: the paper's IACA (2-3e5 N m) fits its sign-function SMC on an ~18 kN m/s
    slew-limited actuator (the paper's law: abs-hil's default behind it is a boundary layer)."""
    from abs_hil.nodes.loop import RunConfig, simulate

    paper = RunConfig(controller="smc", actuator="lag", truth_inputs=True, boundary_layer=0.0, paper_gains=True)
    r = simulate(scenario("high_mu"), paper)
    assert 1.5e5 < r.kpis.iaca_nm < 4.5e5
    assert run("high_mu", "smc", truth_inputs=True).kpis.iaca_nm > 20 * r.kpis.iaca_nm


def test_run_is_deterministic() -> None:
    from abs_hil.nodes.loop import RunConfig, simulate

    a = simulate(scenario("high_mu"), RunConfig(controller="smc-ndob"))
    b = simulate(scenario("high_mu"), RunConfig(controller="smc-ndob"))
    timing = {"wall_s": 0, "step_time": 0}  # the host's clock, not the stop
    assert a.summary() | timing == b.summary() | timing
    assert a.summary()["step_time"]["count"] == b.summary()["step_time"]["count"]
