"""Every option reaches the child that needs it: a node's config, written as its command line
and read back by the command the child runs, is the same config."""

from __future__ import annotations

from dataclasses import fields
from pathlib import Path

import pytest

from abs_hil.cli import build_parser
from abs_hil.cli.nodes import plant_config, service_config
from abs_hil.contract.codec import DEFAULT_DBC
from abs_hil.nodes.bus import BusSpec
from abs_hil.nodes.controller_node import ServiceConfig
from abs_hil.nodes.loop import RunConfig, controller_config
from abs_hil.nodes.plant_node import PlantNodeConfig
from abs_hil.tools.faults import CampaignConfig, campaign_plant, campaign_service, controller_command, plant_command
from abs_hil.tools.runner import controller_args, plant_args
from conftest import scenario

BUS = BusSpec("udp_multicast", "239.74.163.2", (("port", 43114),))
RULES = str(Path(__file__).resolve().parents[1] / "abs_hil" / "controllers" / "rule_based.yaml")


def flagged(cfg: object) -> list[str]:
    """The fields of a config that have a command-line flag and differ from their default."""
    out = []
    for f in fields(cfg):
        if f.metadata.get("flag"):
            default = f.default_factory() if callable(f.default_factory) else f.default
            assert getattr(cfg, f.name) != default, f"{f.name} is at its default: the test would not see it lost"
            out.append(f.name)
    return out


def test_every_plant_option_reaches_the_plant_process() -> None:
    cfg = PlantNodeConfig(
        mode="realtime",
        rate_hz=250.0,
        actuator="hydraulic",
        plant_step_s=0.00025,
        command_timeout_s=0.03,
        max_command_age=None,
        resume_cycles=5,
        resume_backoff_s=0.3,
        spin_us=123.0,
        command_deadline=None,
        wait_controller_s=2.5,
        dbc=str(DEFAULT_DBC),
        secoc=True,
        secoc_key="/keys/abs-hil.key",
    )
    assert len(flagged(cfg)) == 14
    args = build_parser().parse_args(["plant", *plant_args(BUS, "high_mu", cfg)])
    assert plant_config(args) == cfg
    assert args.scenario == "high_mu" and args.interface == "udp_multicast" and args.format == "json"


@pytest.mark.parametrize("algo", ["smc", "rule-based"])
def test_every_controller_option_reaches_the_controller_process(algo: str, tmp_path: Path) -> None:
    sc = scenario("low_mu")
    run = RunConfig(
        controller=algo,
        actuator="lag",
        gains=(20.5, 9.25),
        control_period_s=0.002,
        tire_model_error=0.15,
        boundary_layer=0.05,
        select_low_rear=True,
        algo_params=RULES,
        algo_values=(("slip_hold", 0.11), ("slip_dump", 0.175)),
        truth_inputs=True,
    )
    cfg = ServiceConfig(
        algo=algo,
        controller=controller_config(run, run.gains),
        watchdog_cycles=4,
        hold_cycles=2,
        output="valve",
        spin_us=55.0,
        dbc=str(DEFAULT_DBC),
        send_estimates=True,
        secoc=True,
        secoc_key="/keys/abs-hil.key",
        dtc_file=str(tmp_path / "dtc.json"),
        diag_ids=(0x710, 0x718, 0x700),
    )
    assert len(flagged(cfg)) == 11 and len(flagged(cfg.controller)) == 9
    args = build_parser().parse_args(["controller", *controller_args(BUS, "low_mu", cfg)])
    assert service_config(args, sc) == cfg


def test_the_campaign_hands_its_nodes_the_same_configs() -> None:
    cfg = CampaignConfig(
        bus_a=BUS, bus_b=None, out_dir=Path("."), scenario="low_mu", rate_hz=100.0, max_command_age=None
    )
    parser = build_parser()
    plant = parser.parse_args(plant_command(cfg))
    assert plant_config(plant) == campaign_plant(cfg)
    assert plant_config(plant).command_timeout_s == pytest.approx(0.03)  # three cycles at 100 Hz
    ctrl = parser.parse_args(controller_command(cfg, BUS))
    assert service_config(ctrl, scenario("low_mu")) == campaign_service(cfg)


def test_a_runs_scenario_values_reach_both_nodes_processes() -> None:
    """`run --set KEY=VALUE` over a bus: the plant and the controller process each load the
    scenario with the same values."""
    from abs_hil.cli.common import scenario_from
    from plant_emulator.scenario import load_scenario

    overrides = ["road.mu=0.72", "vehicle.mass_kg=1250.5"]
    expected = load_scenario("high_mu", {"road.mu": 0.72, "vehicle.mass_kg": 1250.5})
    assert expected != scenario("high_mu")
    plant = build_parser().parse_args(["plant", *plant_args(BUS, "high_mu", PlantNodeConfig(), overrides)])
    ctrl = build_parser().parse_args(["controller", *controller_args(BUS, "high_mu", ServiceConfig(), overrides)])
    for args in (plant, ctrl):
        assert args.overrides == overrides and scenario_from(args) == expected
