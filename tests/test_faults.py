"""The fault campaign, ``abs-hil faults``, as a user runs it: every line of docs/faults.md's fault
table, with the plant, the controller, the gateway and any third node as separate processes
(udp_multicast in a private network namespace; the kill cases also over vcan in vcan-vm)."""

from __future__ import annotations

import functools
import json
import subprocess
import sys
from pathlib import Path

import can
import pytest
from netns import ROOT, in_vcan_vm, needs_netns, needs_vcan

from abs_hil.contract.codec import E2E_SIGNALS, RUN_COMMANDS, SENSOR_MESSAGES, Codec
from abs_hil.nodes.realtime import host_steal_pct
from abs_hil.tools.faults import (
    CASE_NAMES,
    CASES,
    FLOOD_HZ,
    CaseEvidence,
    ControllerReport,
    PlantReport,
    ThirdNodeReport,
    bus_witness,
    clean_run_faults,
    is_flood,
    replay_premise_broken,
    timing_misses,
)
from abs_hil.tools.faults.summaries import Latency

FIELDS = {"fault", "detected", "detection_ms", "reaction", "bd_ratio", "frames_rejected", "logger_frames_lost"}


def abs_hil(*args: str, timeout: float = 900) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "abs_hil", *args], capture_output=True, text=True, cwd=ROOT, timeout=timeout
    )


@functools.cache
def campaign(out: str) -> tuple[subprocess.CompletedProcess, dict[str, dict]]:
    p = abs_hil("faults", "--format", "json", "--out", out)
    full = {row["fault"]: row for row in json.loads((Path(out) / "faults.json").read_text())} if p.stdout else {}
    return p, full


@pytest.fixture(scope="module")
def matrix(tmp_path_factory: pytest.TempPathFactory) -> tuple[list[dict], dict[str, dict], int]:
    p, full = campaign(str(tmp_path_factory.mktemp("faults")))
    assert p.stdout, p.stderr[-3000:]
    return json.loads(p.stdout), full, p.returncode


@needs_netns
def test_the_matrix_is_a_list_of_rows_every_case_holds_and_the_logger_lost_nothing(matrix) -> None:
    rows, _, returncode = matrix
    assert [row["fault"] for row in rows] == list(CASE_NAMES)
    assert returncode == (0 if all(row["holds"] and not row["timing_misses"] for row in rows) else 1)
    for row in rows:
        assert set(row) >= FIELDS, row["fault"]
        assert row["holds"], (row["fault"], row["violations"])
        assert row["logger_frames_lost"] == 0 and row["logger_frames"] > 3000, row["fault"]


@needs_netns
def test_a_clean_run_through_the_campaign_is_clean(matrix) -> None:
    row = matrix[1]["baseline"]
    plant = row["nodes"]["plant"]
    assert not row["violations"]  # a lamp, a fallback or its wheel lock only where the host stalled a node
    assert plant["stale_commands"] <= 0.01 * plant["steps"]  # a loaded host may make a command late
    assert row["sensor_silence_max_ms"] > 0.0
    assert row["bd_ratio"] < 1.02


@needs_netns
@pytest.mark.parametrize(
    "name",
    ["drop_1pct", "drop_10pct", "burst_50ms", "delay_1ms", "delay_2ms", "delay_5ms", "jitter_0_5ms", "reorder_5pct"],
)
def test_loss_delay_and_reordering_degrade_no_worse_than_base_braking(matrix, name: str) -> None:
    row = matrix[1][name]
    assert row["bd_ratio"] <= row["bd_ratio_base_braking"]
    assert row["detected"] or name == "delay_1ms"


@needs_netns
def test_a_burst_trips_both_watchdogs_and_both_recover(matrix) -> None:
    row = matrix[1]["burst_50ms"]
    ctrl, plant = row["nodes"]["controller"], row["nodes"]["plant"]
    assert ctrl["passive_episodes"] >= 1
    assert plant["fallback_episodes"] >= 1 and plant["abs_regained_at_s"] > plant["abs_lost_at_s"]
    # 3 cycles of 5 ms, checked per step: never sooner; later only by the host's late wake-ups,
    # which the controller's own figure leaves out (the raw one is a timing figure)
    assert row["detection_ms"] >= 15.0
    assert ctrl["watchdog_detection_own"]["max_us"] / 1000.0 <= 25.0


@needs_netns
def test_a_loop_slower_than_one_cycle_is_a_fault_not_a_command(matrix) -> None:
    for name in ("delay_2ms", "delay_5ms", "jitter_0_5ms"):
        plant = matrix[1][name]["nodes"]["plant"]
        assert plant["stale_commands"] > 100 and plant["abs_lost_at_s"] is not None


@needs_netns
def test_duplicates_and_corrupt_frames_are_rejected_and_counted(matrix) -> None:
    dup = matrix[1]["duplicate_5pct"]
    assert 0 < dup["rejections"]["controller"]["repeated_counter"] <= dup["nodes"]["gateway"]["a_to_b"]["duplicated"]
    bad = matrix[1]["corrupt_2pct"]
    gateway = bad["nodes"]["gateway"]
    assert bad["rejections"]["controller"]["bad_crc"] == gateway["a_to_b"]["corrupted"] > 20
    assert 0 < bad["rejections"]["plant"]["bad_crc"] <= gateway["b_to_a"]["corrupted"]


@needs_netns
@pytest.mark.parametrize(
    ("name", "cause"),
    [
        ("spoof_commands", "bad_crc"),
        ("stale_replay", "stale_counter"),
        ("wrong_dlc", "wrong_dlc"),
        ("out_of_range", "out_of_range"),
        ("flood_bad_crc", "bad_crc"),
    ],
)
def test_every_frame_of_a_third_node_is_rejected_none_applied(matrix, name: str, cause: str) -> None:
    row = matrix[1][name]
    if name == "stale_replay" and (why := row["not_judged"]):
        pytest.skip(f"stale_replay not judged: {why}")
    sent = row["nodes"]["third_node"]["sent"]
    commands = sent.get("BrakeTorqueCommand", 0)
    sensors = sum(n for msg, n in sent.items() if msg != "BrakeTorqueCommand")
    assert row["rejections"]["plant"].get(cause, 0) == commands
    assert row["rejections"]["controller"].get(cause, 0) == sensors
    assert commands + sensors > 500
    assert row["warning_lamp_frames"] > 0
    assert row["bd_ratio"] < 1.02 or name.startswith("flood")  # a flood's BD is a timing figure (below)


@needs_netns
def test_a_flood_leaves_the_controller_answering_every_cycle_and_its_timing_is_judged(matrix) -> None:
    """What a flood may not do on any host: the controller answers every sensor cycle. How
    fast it answers is a figure (latency p99 with and without the flood), reported and
    judged in the row, not asserted here: it depends on the CPU the host gives."""
    for name in ("flood_foreign", "flood_bad_crc"):
        row = matrix[1][name]
        assert row["nodes"]["third_node"]["sent_total"] > 2000  # a flood, at whatever rate the host allowed
        assert row["controller_latency_us"]["count"] >= 0.99 * row["nodes"]["plant"]["steps"]  # answered every cycle
        late = row["controller_latency_us"]["p99_us"] >= 5000.0  # one 200 Hz cycle
        assert bool(row["timing_misses"]) == (late or row["bd_ratio"] > 1.02), row["timing_misses"]
        assert row["host_steal_pct"] is None or 0.0 <= row["host_steal_pct"] <= 100.0


def test_a_replay_that_a_stalled_third_node_sent_too_late_is_not_judged() -> None:
    def row(age_ms: float) -> CaseEvidence:
        return CaseEvidence(
            rate_hz=200.0,
            timeout_cycles=3,
            plant=PlantReport(rate_hz=200.0, lateness_max_us=3000.0),
            third_node=ThirdNodeReport("replay", replay_age_max_ms=age_ms),
            third_node_rate_hz=0.0,
        )

    assert replay_premise_broken(row(34.9)) is None  # under 7 cycles: its counter reads as stale
    assert "35.1 ms old" in replay_premise_broken(row(35.1))


def test_timing_misses_are_the_figures_against_the_cycle() -> None:
    cases = {case.name: case for case in CASES}
    flood, spoof, baseline = cases["flood_bad_crc"], cases["spoof_commands"], cases["baseline"]
    assert flood.third_node[2] == FLOOD_HZ

    def row(case, p99_us: float, bd: float) -> CaseEvidence:
        return CaseEvidence(
            rate_hz=200.0,
            timeout_cycles=3,
            plant=PlantReport(rate_hz=200.0),
            controller=ControllerReport(latency=Latency(p99_us=p99_us)),
            third_node_rate_hz=case.third_node[2] if case.third_node else None,
            bd_ratio=bd,
        )

    assert is_flood(row(flood, 0.0, 1.0)) and not is_flood(row(spoof, 0.0, 1.0))
    assert timing_misses(row(flood, 4999.0, 1.0199)) == []
    assert len(timing_misses(row(flood, 5000.0, 1.0199))) == 1
    assert len(timing_misses(row(flood, 4000.0, 1.0201))) == 1
    assert len(timing_misses(row(spoof, 4000.0, 1.03))) == 0  # its BD is judged as a violation
    assert len(timing_misses(row(spoof, 6000.0, 1.0))) == 1
    assert timing_misses(row(baseline, 9000.0, 1.05)) == []
    assert host_steal_pct((10, 1000), (60, 1200)) == 25.0 and host_steal_pct(None, (1, 2)) is None


@needs_netns
def test_killed_nodes_are_detected_in_time_and_the_loop_recovers(matrix) -> None:
    killed = matrix[1]["plant_killed"]
    ctrl = killed["nodes"]["controller"]
    assert ctrl["runs_started"] == 2 and ctrl["passive_episodes"] >= 1 and killed["warning_lamp_frames"] > 0
    assert 15.0 <= killed["detection_ms"] <= 25.0  # the watchdog: 3 cycles of 5 ms
    assert killed["sensor_silence_max_ms"] > 500.0  # the bus saw it: the next plant came 0.5 s later
    lost = matrix[1]["controller_killed"]
    killed = lost["kill_episode"]  # found by the machine's clock: simulated time lags it after a slip
    assert killed["detected_after_kill_ms"] > 0.0 and 15.0 <= lost["detection_ms"] <= 25.0
    assert killed["regained_after_kill_s"] > 0.5  # the new controller, started 0.5 s after the kill


def _write_log(path: Path, frames: list[tuple[float, str, dict[str, float]]]) -> None:
    codec = Codec()
    with can.Logger(str(path)) as log:
        for t, name, values in frames:
            msg = codec.db.get_message_by_name(name)
            signals = {s.name: s.minimum or 0.0 for s in msg.signals if s.name not in E2E_SIGNALS}
            frame = codec.encode(name, signals | values)
            frame.timestamp = t
            log.on_message_received(frame)


def test_the_bus_witness_sees_the_plant_silent_within_a_run_only(tmp_path: Path) -> None:
    start, stop = {"Command": RUN_COMMANDS["start"]}, {"Command": RUN_COMMANDS["stop"]}
    cycle = [(name, {}) for name in SENSOR_MESSAGES]
    frames = [(100.0, "RunControl", start)]
    times = [100.004 + 0.005 * k for k in range(10)] + [100.080 + 0.005 * k for k in range(10)]  # a 31 ms stall
    frames += [(t + 1e-5 * i, name, v) for t in times for i, (name, v) in enumerate(cycle)]
    frames += [(100.2, "ControllerStatus", {"WarningLamp": 1}), (100.21, "RunControl", stop)]
    frames += [(101.0 + 1e-5 * i, name, v) for i, (name, v) in enumerate(cycle)]  # after the stop: no silence
    frames += [(102.0, "RunControl", start), (102.003, "WheelLoads", {})]  # killed before a whole cycle
    frames += [(102.5, "RunControl", start)]  # the next plant's start ends the killed one's silence
    _write_log(tmp_path / "bus.blf", frames)
    witness = bus_witness(tmp_path / "bus.blf", None)
    assert witness == {
        "warning_lamp_frames": 1,
        "sensor_silence_max_ms": pytest.approx(500.0, abs=0.01),
        "abs_off_frames": 0,
    }
    _write_log(tmp_path / "short.blf", frames[:-2])
    assert bus_witness(tmp_path / "short.blf", None)["sensor_silence_max_ms"] == pytest.approx(31.0, abs=0.01)


def _clean_row(
    lamp: int = 0,
    silence_ms: float = 6.0,
    lost_at: float | None = None,
    stall_ms: float = 2.0,
    lock: bool = False,
    rejected: int = 0,
) -> CaseEvidence:
    return CaseEvidence(
        rate_hz=200.0,
        timeout_cycles=2,
        plant=PlantReport(rate_hz=200.0, abs_lost_at_s=lost_at, lateness_max_us=900.0, command_timeout_s=0.01),
        controller=ControllerReport(watchdog_s=0.015, latency=Latency(max_us=stall_ms * 1000.0)),
        wheel_lock=lock,
        frames_rejected=rejected,
        warning_lamp_frames=lamp,
        sensor_silence_max_ms=silence_ms,
    )


def test_a_lamp_a_fallback_or_a_lock_in_a_clean_run_needs_a_stalled_node() -> None:
    assert clean_run_faults(_clean_row()) == []
    assert clean_run_faults(_clean_row(lamp=2, silence_ms=31.0)) == []  # the bus saw the plant silent
    assert clean_run_faults(_clean_row(lost_at=0.7, stall_ms=17.4)) == []  # the controller stalled 3.5 cycles
    (lamp,) = clean_run_faults(_clean_row(lamp=2, silence_ms=8.5))
    assert "8.5 ms" in lamp and "15 ms" in lamp
    (fallback,) = clean_run_faults(_clean_row(lost_at=0.7, stall_ms=9.0))
    assert "0.7 s" in fallback and "10 ms" in fallback
    assert clean_run_faults(_clean_row(rejected=3)) == ["a clean run rejected 3 frames"]
    assert clean_run_faults(_clean_row(lost_at=0.7, stall_ms=22.0, lock=True)) == []  # base braking locked it
    (lock,) = clean_run_faults(_clean_row(lock=True))
    assert "locked" in lock


def test_a_wrong_case_name_is_one_line_and_exit_2() -> None:
    p = abs_hil("faults", "--a-iface", "vcan0", "--only", "baseline,nosuch", timeout=60)
    assert p.returncode == 2 and p.stderr.count("\n") == 1 and "nosuch" in p.stderr


#: A long stop for the kill cases in vcan-vm: starting a node there took 3-7 s (its one CPU
#: shared with the running nodes; a system call 40-50 us), so the new controller must find
#: the stop still running.
VCAN_KILL_SCENARIO = """name: vcan_kill_long_stop
description: low_mu from 100 km/h, about 10 s of braking
initial_speed_kmh: 100
exit_speed_kmh: 5
road: {mu: 0.3}
driver: {brake_torque_front_nm: 2500, brake_torque_rear_nm: 1500}
gains: {smc: [51, 35], smc-ndob: [16, 15]}
max_time_s: 40
"""


@needs_vcan
def test_kill_cases_over_real_vcan(tmp_path: Path) -> None:
    """In vcan-vm: what happens, over real vcan0, not how fast. All the processes share the
    guest's one CPU, where a system call costs 40-50 us and a clock read 26-47 us (0.3 us
    and 0.2 us on the host): at 200 Hz the plant, the controller and the logger need about
    the whole CPU and the loop misses cycles before any kill. So the cases run at 50 Hz, on
    a stop long enough for a restarted node; detection times are asserted over the
    namespace transport (test_killed_nodes_are_detected_in_time_and_the_loop_recovers).

    The premise is a loop that runs there at all: a clean stop first. On a heavily loaded
    host the guest's system calls slow down by another factor of several (a 50 Hz
    controller took p50 33 ms a cycle once), and then no kill can be judged: the test
    skips, saying so, rather than pass or fail on the host's load."""
    out, scenario = tmp_path / "vcan", tmp_path / "long_stop.yaml"
    scenario.write_text(VCAN_KILL_SCENARIO)
    cases = f"--only baseline,plant_killed,controller_killed --rate 50 --scenario {scenario}"
    p = in_vcan_vm(f"{sys.executable} -m abs_hil faults --a-iface vcan0 {cases} --format json --out {out}")
    assert p.stdout, p.stderr[-3000:]
    rows = {row["fault"]: row for row in json.loads((out / "faults.json").read_text())}
    clean = rows["baseline"]
    assert clean["failures"] == [] and clean["nodes"]["controller"]["cycles"] > 0
    if clean["missed_commands_pct"] > 20.0:
        pytest.skip(
            f"vcan-vm cannot run a 50 Hz loop now: its clean stop missed {clean['missed_commands_pct']} % of "
            f"the commands (controller latency p50 {clean['controller_latency_us']['p50_us']} us)"
        )
    killed = rows["plant_killed"]
    ctrl = killed["nodes"]["controller"]
    assert ctrl["runs_started"] == 2 and ctrl["passive_episodes"] >= 1 and killed["warning_lamp_frames"] > 0
    assert ctrl["watchdog_detection"]["count"] >= 1 and killed["failures"] == []
    lost = rows["controller_killed"]
    # the episode the kill caused, found by the machine's clock: on the guest's slow CPU the
    # plant's schedule slips and its simulated time lags the wall clock
    killed = lost["kill_episode"]
    assert killed is not None and killed["detected_after_kill_ms"] > 0.0
    assert killed["regained_at_s"] is not None and lost["failures"] == []  # the new controller took over
