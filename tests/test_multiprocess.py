"""Plant and controller as two OS processes over python-can's udp_multicast interface,
inside a private network namespace (no traffic leaves it)."""

from __future__ import annotations

import json
import subprocess
import sys
import threading
import time

import pytest
from netns import ABS_HIL, GROUP, NETNS, in_netns

from abs_hil.nodes.loop import RunConfig, simulate
from abs_hil.tools.runner import NodeFailed, _await_line, _wait
from conftest import scenario

BUS = f"--interface udp_multicast --channel {GROUP}"
pytestmark = NETNS


@pytest.mark.parametrize("cache", ["warm", "cold"])
def test_lockstep_between_processes_equals_the_quantised_offline_loop(cache: str, tmp_path) -> None:
    """Also as a fresh checkout's first run, or the first after an edit: each node then
    compiles its code first (about 12 s here), and the run must still wait for both."""
    cold = f"NUMBA_CACHE_DIR={tmp_path} " if cache == "cold" else ""  # an empty cache
    p = in_netns(f"{cold}{ABS_HIL} run {BUS} --scenario low_mu --algo smc-ndob --no-log --format json")
    assert p.returncode == 0, p.stderr
    run = json.loads(p.stdout)
    offline = simulate(scenario("low_mu"), RunConfig(controller="smc-ndob", quantise=True)).summary()
    for key in ("bd_m", "ise", "iaca_nm", "wheel_lock"):
        assert run[key] == offline[key], key
    assert run["nodes_ok"] and run["controller_node"]["runs_started"] == 1
    assert run["plant"]["missing_commands"] == 0 and run["plant"]["rejected_total"] == 0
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


def test_a_series_of_stops_is_fresh_each_stop() -> None:
    """plant --stops: one long-lived plant runs stop after stop against one controller; in
    lockstep every stop is the quantised offline loop again (a fresh vehicle, record and E2E
    state each time), and the controller counts each as a run."""
    p = in_netns(
        'cd "$(mktemp -d)"; '
        f"{ABS_HIL} controller {BUS} --scenario low_mu --format json > ctrl.json & C=$!; "
        f"{ABS_HIL} plant {BUS} --scenario low_mu --stops 3 --format json; "
        "kill -TERM $C; wait $C; echo; cat ctrl.json"
    )
    assert p.returncode == 0, p.stderr
    plant_json, ctrl_json = p.stdout.split("\n}\n", 1)
    series, ctrl = json.loads(plant_json + "\n}"), json.loads(ctrl_json)
    offline = simulate(scenario("low_mu"), RunConfig(controller="smc-ndob", quantise=True)).summary()
    assert series["stops"] == 3 and len(series["each"]) == 3 and ctrl["runs_started"] == 3
    assert [s["bd_m"] for s in series["each"]] == [offline["bd_m"]] * 3
    assert series["bd_ratio"]["stdev"] == 0.0 and series["fallback_stops"] == 0
    assert ctrl["rejected_total"] == 0 and sum(s["plant"]["rejected_total"] for s in series["each"]) == 0


#: A run whose controller child refuses its arguments (the command line refuses them itself,
#: so the runner is handed them directly).
FAILING_RUN = f"""
import json, threading
from dataclasses import replace
from abs_hil.nodes.bus import BusSpec
from abs_hil.tools.runner import run_in_processes
from abs_hil.nodes.controller_node import ServiceConfig
from abs_hil.nodes.plant_node import PlantNodeConfig
from plant_emulator.scenario import load_scenario
outcome = run_in_processes(load_scenario("low_mu"), "low_mu", BusSpec("udp_multicast", "{GROUP}"),
    ServiceConfig(watchdog_cycles=0), PlantNodeConfig(wait_controller_s=1.0), threading.Event(), 120.0)
print(json.dumps({{"ok": outcome.ok, "failures": outcome.failures, **outcome.summary}}))
"""


def test_run_reports_a_node_that_failed() -> None:
    """The controller child refuses its arguments; the plant completes on base braking; the run says so."""
    p = in_netns(f"{sys.executable} -c '{FAILING_RUN}'")
    assert p.returncode == 0, p.stderr
    run = json.loads(p.stdout.strip().splitlines()[-1])
    assert not run["ok"] and any("controller" in f for f in run["failures"])
    assert run["plant"]["abs_lost_at_s"] is not None and run["wheel_lock"]


def test_python_can_environment_configuration_is_honoured(tmp_path) -> None:
    """No bus flags: python-can's CAN_INTERFACE / CAN_CHANNEL select the bus. The logger records
    until the plant's stop is over (a fixed window lost the stop to a slow start on a busy host)."""
    p = in_netns(
        f"CAN_INTERFACE=udp_multicast CAN_CHANNEL={GROUP} {ABS_HIL} log -o {tmp_path}/env.log --duration 300 "
        f"--format json > {tmp_path}/log.json 2> {tmp_path}/log.err & L=$!; "
        f"for _ in $(seq 1200); do grep -q recording {tmp_path}/log.err && break; sleep 0.05; done; "
        f"CAN_INTERFACE=udp_multicast CAN_CHANNEL={GROUP} {ABS_HIL} plant --scenario low_mu --wait-controller 0.5 "
        f"--format json > {tmp_path}/plant.json; kill -INT $L; wait $L"
    )
    assert p.returncode == 0, p.stderr
    plant = json.loads((tmp_path / "plant.json").read_text())
    logged = json.loads((tmp_path / "log.json").read_text())
    assert plant["plant"]["steps"] > 100
    assert logged["per_message"].get("VehicleReference", 0) > 100


WAIT = 'w() { for _ in $(seq 600); do grep -q "$1" "$2" 2>/dev/null && return; sleep 0.05; done; }; '


def test_plant_killed_mid_stop_controller_goes_passive_then_serves_the_next_plant(tmp_path) -> None:
    p = in_netns(
        f"cd {tmp_path}; {WAIT}"
        f"{ABS_HIL} controller {BUS} --scenario low_mu --format json > c.json 2> c.err & C=$!; w serving c.err; "
        f"{ABS_HIL} plant {BUS} --scenario low_mu --mode realtime --rate 200 > /dev/null 2> p1.err & P=$!; "
        # killed 2 s into its stop: on a loaded host a plant may take that long to start
        'w "abs-hil plant" p1.err; sleep 2; kill -KILL $P; wait $P; sleep 0.5; '
        f"{ABS_HIL} plant {BUS} --scenario low_mu --mode realtime --rate 200 --format json > p2.json; "
        "sleep 0.3; kill -INT $C; wait $C"
    )
    assert p.returncode == 0, p.stderr
    ctrl = json.loads((tmp_path / "c.json").read_text())
    second = json.loads((tmp_path / "p2.json").read_text())
    assert ctrl["runs_started"] == 2 and ctrl["passive_episodes"] >= 1  # the kill (a load hiccup may add more)
    # the watchdog, 3 cycles at 200 Hz: never sooner, and within it, a cycle and 5 ms of the
    # controller's own time (the raw figure adds the host's late wake-ups: a timing figure)
    assert ctrl["watchdog_detection"]["max_us"] >= 3 * 5000
    assert ctrl["watchdog_detection_own"]["max_us"] <= 3 * 5000 + 5000 + 5000
    # the controller resynced to the new plant: it rejected none of its frames (with the old
    # run's counters it would reject the new ones), and the plant none of its commands
    assert ctrl["rejected_total"] == 0 and second["reached_exit"], ctrl["rejections"]
    assert second["plant"]["rejected_total"] == 0, second["plant"]["rejections_by_message"]


def test_controller_killed_mid_stop_plant_falls_back_to_base_braking(tmp_path) -> None:
    p = in_netns(
        f"cd {tmp_path}; {WAIT}"
        f"{ABS_HIL} controller {BUS} --scenario low_mu > /dev/null 2> c.err & C=$!; w serving c.err; "
        f"( sleep 2; kill -KILL $C ) & "
        f"{ABS_HIL} plant {BUS} --scenario low_mu --mode realtime --format json > p.json"
    )
    assert p.returncode == 0, p.stderr
    plant = json.loads((tmp_path / "p.json").read_text())["plant"]
    # the last episode, whichever stall or kill began it, lasts to the end: no controller came back
    assert plant["fallbacks"] and plant["fallbacks"][-1]["regained_at_s"] is None
    assert plant["base_braking_cycles"] > 100 and plant["abs_lost_at_s"] is not None


def test_run_leaves_no_orphan_when_a_child_dies(tmp_path) -> None:
    from plant_emulator.scenario import scenario_path

    # a scenario path unique to this test, so that pkill/pgrep match only this run's children
    own = tmp_path / "orphan_test_low_mu.yaml"
    own.write_text(scenario_path("low_mu").read_text())
    pattern = f"abs_hi[l] (controller|plant) .*{own}"
    p = in_netns(
        f"cd {tmp_path}; ( sleep 3; pkill -KILL -f 'abs_hi[l] controller .*{own}' ) & "
        f"{ABS_HIL} run {BUS} --scenario {own} --mode realtime --no-log --format json > run.json; echo rc=$?; "
        f"sleep 0.5; pgrep -f '{pattern}' && echo ORPHANS || echo clean"
    )
    assert "rc=1" in p.stdout and "clean" in p.stdout and "ORPHANS" not in p.stdout, p.stdout + p.stderr
    run = json.loads((tmp_path / "run.json").read_text())
    assert not run["nodes_ok"] and run["plant"]["abs_lost_at_s"] is not None


def _child(script: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def test_the_run_starts_its_plant_once_the_controller_serves() -> None:
    """``abs-hil run`` between processes waits for the controller's 'serving' line (its
    start-up compiled the law for 12 s after an edit, longer than the plant waits for it),
    keeping what it wrote for the run's error; one that exits first is reported after the
    stop, one not ready in time is a failure, and a stop request starts no plant."""
    slow = _child(
        "import sys, time; print('loading', file=sys.stderr, flush=True); time.sleep(0.5); "
        "print('x, serving (Ctrl-C to stop)', file=sys.stderr, flush=True); time.sleep(30)"
    )
    started = time.monotonic()
    seen, late = _await_line(slow, "serving", threading.Event(), 20.0)
    assert late is None and "loading\n" in seen and time.monotonic() - started >= 0.5
    slow.kill()
    slow.wait()
    quits = _child("import sys; print('bad flag', file=sys.stderr); sys.exit(2)")
    assert _await_line(quits, "serving", threading.Event(), 20.0) == ("bad flag\n", None)
    quits.wait()
    mute = _child("import time; time.sleep(30)")
    assert _await_line(mute, "serving", threading.Event(), 0.3) == ("", "the controller did not serve within 0.3 s")
    stop = threading.Event()
    stop.set()
    with pytest.raises(NodeFailed, match="stopped before the controller served"):
        _await_line(mute, "serving", stop, 20.0)
    mute.kill()
    mute.wait()


def test_a_stop_request_reaches_the_child_once_and_stays_set() -> None:
    """A stop asked of the run is forwarded to the child as one SIGINT, and the run still
    knows it was asked (a lockstep stop ended early is not a lost lockstep)."""
    counts = _child(
        "import signal, sys, time; n = []; signal.signal(signal.SIGINT, lambda *_: n.append(1)); "
        "print('ready', file=sys.stderr, flush=True); time.sleep(1.0); print(len(n))"
    )
    assert _await_line(counts, "ready", threading.Event(), 20.0)[1] is None
    stop = threading.Event()
    stop.set()
    out, _ = _wait("child", counts, stop, 20.0)
    assert out.split() == ["1"] and stop.is_set()
