"""Plant and controller as two OS processes over python-can's udp_multicast interface,
inside a private network namespace (no traffic leaves it)."""

from __future__ import annotations

import json

import pytest
from netns import ABS_HIL, GROUP, in_netns, needs_netns

from abs_hil.simulation import RunConfig, simulate
from conftest import scenario

BUS = f"--interface udp_multicast --channel {GROUP}"
pytestmark = needs_netns


def test_lockstep_between_processes_equals_the_quantised_offline_loop() -> None:
    p = in_netns(f"{ABS_HIL} run {BUS} --scenario low_mu --algo smc-ndob --no-log --format json")
    assert p.returncode == 0, p.stderr
    run = json.loads(p.stdout)
    offline = simulate(scenario("low_mu"), RunConfig(controller="smc-ndob", quantise=True)).summary()
    for key in ("bd_m", "ise", "iaca_nm", "wheel_lock"):
        assert run[key] == offline[key], key
    assert run["nodes_ok"] and run["controller_node"]["runs_started"] == 1
    assert run["controller_node"]["latency"]["count"] == run["controller_node"]["cycles"] > 0


def test_realtime_between_processes_counts_its_timing() -> None:
    p = in_netns(f"{ABS_HIL} run {BUS} --scenario low_mu --mode realtime --no-log --format json")
    assert p.returncode == 0, p.stderr
    run = json.loads(p.stdout)
    plant = run["plant"]
    assert run["reached_exit"] and run["nodes_ok"]
    assert plant["mode"] == "realtime" and plant["lateness"]["count"] == plant["steps"] + 1
    assert 0 <= plant["missing_commands"] <= plant["steps"] + 1
    assert run["sim_s"] == pytest.approx(plant["steps"] / 1000.0, abs=0.002)


def test_two_terminals_as_a_user_would_start_them() -> None:
    """The controller serves; a plant runs twice against it; SIGTERM ends it with a summary."""
    p = in_netns(
        'cd "$(mktemp -d)"; '
        f"{ABS_HIL} controller {BUS} --algo smc --scenario low_mu --format json > ctrl.json & C=$!; "
        f"{ABS_HIL} plant {BUS} --scenario low_mu --format json > p1.json && "
        f"{ABS_HIL} plant {BUS} --scenario low_mu --format json > p2.json; "
        "kill -TERM $C; wait $C; echo controller_rc=$?; cat ctrl.json"
    )
    assert p.returncode == 0, p.stderr
    assert "controller_rc=0" in p.stdout
    summary = json.loads(p.stdout.split("controller_rc=0", 1)[1])
    assert summary["runs_started"] == 2 and summary["algo"] == "smc"
    assert summary["rejected_total"] == 0


def test_run_exits_non_zero_when_a_node_fails() -> None:
    """The controller child refuses its arguments; the plant completes on base braking; run says so."""
    p = in_netns(
        f"{ABS_HIL} run {BUS} --scenario low_mu --watchdog-cycles 0 --wait-controller 1 --no-log --format json"
    )
    assert p.returncode == 1, p.stderr
    run = json.loads(p.stdout)
    assert not run["nodes_ok"] and any("controller" in f for f in run["failures"])
    assert run["plant"]["abs_lost_at_s"] is not None and run["wheel_lock"]


def test_python_can_environment_configuration_is_honoured(tmp_path) -> None:
    """No bus flags: python-can's CAN_INTERFACE / CAN_CHANNEL select the bus."""
    p = in_netns(
        f"CAN_INTERFACE=udp_multicast CAN_CHANNEL={GROUP} {ABS_HIL} log -o {tmp_path}/env.log --duration 3 "
        f"--format json > {tmp_path}/log.json & L=$!; "
        f"CAN_INTERFACE=udp_multicast CAN_CHANNEL={GROUP} {ABS_HIL} plant --scenario low_mu --wait-controller 0.5 "
        f"--format json > {tmp_path}/plant.json; wait $L"
    )
    assert p.returncode == 0, p.stderr
    plant = json.loads((tmp_path / "plant.json").read_text())
    logged = json.loads((tmp_path / "log.json").read_text())
    assert plant["plant"]["steps"] > 100
    assert logged["per_message"].get("VehicleReference", 0) > 100
