"""The fault campaign, ``abs-hil faults``, as a user runs it: every line of docs/faults.md's fault
table, with the plant, the controller, the gateway and any third node as separate processes
(udp_multicast in a private network namespace; the kill cases also over vcan in vcan-vm)."""

from __future__ import annotations

import functools
import json
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import can
import pytest
from netns import ROOT, in_vcan_vm, needs_netns, needs_vcan

from abs_hil.contract.codec import E2E_SIGNALS, RUN_COMMANDS, SENSOR_MESSAGES, WHEEL_SUFFIX, Codec
from abs_hil.contract.diagnostics import DTC_BY_FAULT, FAILED_SINCE_CLEAR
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
from abs_hil.tools.faults.checks import (
    FRESH_SHARE,
    SENSOR_JUDGED_ABS_S,
    abs_switched_off,
    always,
    clean_bd,
    clean_run,
    controller_kill_handled,
    dtcs_as_stated,
    forgery_exposure,
    kill_premise_broken,
    no_long_lock,
    outage_resynchronised,
    restart_premise_broken,
    run_control_ignored,
    sensor_faults_found,
    stale_demand_handled,
    third_node_rejected,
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


@functools.cache
def secoc_campaign(out: str, fd: bool = False) -> tuple[subprocess.CompletedProcess, dict[str, dict]]:
    """The attacks again, the nodes authenticating their commands and RunControl (a throw-away
    key); with ``fd`` on CAN FD buses, each secured message one FD frame."""
    key = Path(out) / "campaign.key"
    key.write_text("000102030405060708090a0b0c0d0e0f\n")
    cases = "run_control_replayed,run_control_spoofed,forged_commands,stale_replay"
    fd_flag = ["--fd"] if fd else []
    p = abs_hil(
        "faults", "--secoc", "--secoc-key", str(key), *fd_flag, "--only", cases, "--format", "json", "--out", out
    )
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
    broken = not all(row["holds"] and not row["timing_misses"] for row in rows)
    assert returncode == (1 if broken else 3 if any(row["exposed"] for row in rows) else 0)
    for row in rows:
        assert set(row) >= FIELDS, row["fault"]
        assert row["holds"], (row["fault"], row["violations"])
        assert row["logger_frames_lost"] == 0 and row["logger_frames"] > 3000, row["fault"]


@needs_netns
def kept_pace(row: dict) -> bool:
    """A fresh command in 99 % of the plant's cycles or more, and ABS had the brakes throughout."""
    plant = row["nodes"]["plant"]
    return 1.0 - plant["missing_commands"] / plant["steps"] >= FRESH_SHARE and plant["abs_lost_at_s"] is None


def stalled(row: dict) -> bool:
    """A node held up longer than one of the campaign's 5 ms cycles."""
    plant_us = (row["nodes"]["plant"].get("lateness") or {}).get("max_us") or 0.0
    return max(plant_us, row["controller_latency_us"]["max_us"] or 0.0) > 5_000.0


def test_a_clean_run_through_the_campaign_is_clean(matrix) -> None:
    """A clean run rejects nothing, and a lamp, a fallback or its wheel lock come only where
    the host stalled a node; where the host made more than 1 % of the commands late (a
    timing figure, reported) its stop is not judged against the clean bound."""
    row = matrix[1]["baseline"]
    assert not row["violations"]
    assert row["frames_rejected"] == 0 and row["sensor_silence_max_ms"] > 0.0
    slowed = not kept_pace(row)
    assert any("fresh command in" in miss for miss in row["timing_misses"]) == slowed
    assert row["bd_ratio"] < 1.02 or slowed


@needs_netns
@pytest.mark.parametrize(
    "name",
    ["drop_1pct", "drop_10pct", "burst_50ms", "delay_1ms", "delay_2ms", "delay_5ms", "jitter_0_5ms", "reorder_5pct"],
)
def test_loss_delay_and_reordering_degrade_no_worse_than_base_braking(matrix, name: str) -> None:
    """Judged where no node was held up longer than a cycle and ABS did not resume and fall
    back again: a swap costs braking, and the swaps are up to the link and the host
    (docs/faults.md). Where it is not judged, a stop worse than base braking is reported."""
    row = matrix[1][name]
    swaps = row["nodes"]["plant"]["fallback_episodes"] >= 2  # ABS resumed and fell back again
    assert row["bd_ratio"] <= row["bd_ratio_base_braking"] or stalled(row) or swaps  # then a timing miss
    assert any("worse than base braking" in m for m in row["timing_misses"]) == (
        row["bd_ratio"] > row["bd_ratio_base_braking"]
    )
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
    gateway, taken = bad["nodes"]["gateway"], set(bad["nodes"]["controller"]["receives"].values())
    towards_it = sum(n for key, n in gateway["corrupted_ids"]["a_to_b"].items() if int(key, 16) in taken)
    assert bad["rejections"]["controller"]["bad_crc"] == towards_it > 20
    # the bench's truth frames were corrupted too, and never reached the controller
    assert gateway["a_to_b"]["corrupted"] > towards_it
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
    plant, ctrl = row["nodes"]["plant"], row["nodes"]["controller"]
    commands = sent.get("BrakeTorqueCommand", 0)
    # the sensor frames the controller takes: its filters leave out the bench's truth
    sensors = sum(n for msg, n in sent.items() if msg != "BrakeTorqueCommand" and msg in ctrl["receives"])
    # every one rejected for its cause, but those the kernel dropped (counted) for a node behind
    assert commands - (plant["receive_drops"] or 0) <= row["rejections"]["plant"].get(cause, 0) <= commands
    assert sensors - (ctrl["receive_drops"] or 0) <= row["rejections"]["controller"].get(cause, 0) <= sensors
    assert plant["receive_drops"] is not None and ctrl["receive_drops"] is not None  # udp_multicast tells
    assert plant["valid_commands"] <= ctrl["commands_sent"]  # none taken for a command
    assert commands + sensors > 500
    assert row["warning_lamp_frames"] > 0
    # a flood's BD is a timing figure (below); so is a stop whose commands the host made late
    assert row["bd_ratio"] < 1.02 or name.startswith("flood") or not kept_pace(row)


@needs_netns
def test_a_flood_leaves_every_cycle_answered_or_its_frame_lost_and_its_timing_is_judged(matrix) -> None:
    """What a flood may not do on any host: the controller answers every sensor cycle that
    reached it, and a cycle it could not answer lost a frame before it (its alive counters
    show it; on a starved host the kernel drops frames for a node behind a flood). How fast
    it answers is a figure (latency p99 with and without the flood), reported and judged in
    the row, not asserted here: it depends on the CPU the host gives."""
    for name in ("flood_foreign", "flood_bad_crc"):
        row = matrix[1][name]
        assert row["nodes"]["third_node"]["sent_total"] > 2000  # a flood, at whatever rate the host allowed
        ctrl = row["nodes"]["controller"]
        unanswered = row["nodes"]["plant"]["steps"] + 1 - ctrl["commands_sent"]
        # each one's frame lost, or the cycle queued past the counter's span (left unanswered by design)
        assert unanswered <= ctrl["frames_lost_by_counter"] + ctrl["incomplete_cycles"] + ctrl["too_old_to_answer"]
        misses = row["timing_misses"]
        late = row["controller_latency_us"]["p99_us"] >= 5000.0  # one 200 Hz cycle
        assert any("latency p99" in miss for miss in misses) == late, misses
        assert any("under the flood" in miss for miss in misses) == (row["bd_ratio"] > 1.02), misses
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


def test_a_replay_after_the_plant_fell_silent_longer_than_its_delay_is_not_judged() -> None:
    """A plant silent on the bus longer than the replay delay sent nothing newer before the
    replay of its last frame, which then repeats the counter the node took last."""

    def row(silence_ms: float) -> CaseEvidence:
        return CaseEvidence(
            rate_hz=200.0,
            timeout_cycles=3,
            plant=PlantReport(rate_hz=200.0, lateness_max_us=3000.0),
            third_node=ThirdNodeReport("replay", replay_age_max_ms=25.0),
            third_node_rate_hz=0.0,
            sensor_silence_max_ms=silence_ms,
        )

    assert replay_premise_broken(row(20.0)) is None
    assert "silent 21.53 ms" in replay_premise_broken(row(21.53))


def test_a_controller_kill_is_judged_less_the_plants_late_wake_up_and_not_when_abs_was_already_lost() -> None:
    """A kill whose fallback began after it is judged on the plant's own time (the raw
    figure is a timing miss); one that found the plant already in base braking, which a host
    stall had left there, is not judged at all, and says why."""

    def row(
        after_kill_ms: float, raw_ms: float, own_ms: float, regained: float | None = 1.8, margin_s: float = 2.5
    ) -> CaseEvidence:
        episode = {"lost_at_s": 1.0, "after_s": raw_ms / 1e3, "after_own_s": own_ms / 1e3, "regained_at_s": regained}
        return CaseEvidence(
            rate_hz=200.0,
            timeout_cycles=3,
            plant=PlantReport(rate_hz=200.0, steps=790),
            kill="controller",
            kill_episode=episode | {"detected_after_kill_ms": after_kill_ms},
            restart_margin_s=margin_s,
        )

    assert controller_kill_handled(row(16.0, 26.6, 25.0)) == [] and kill_premise_broken(row(16.0, 26.6, 25.0)) is None
    assert [m for m in timing_misses(row(16.0, 26.6, 25.0)) if "26.6 ms" in m]
    assert timing_misses(row(16.0, 25.0, 25.0)) == []
    assert controller_kill_handled(row(16.0, 26.6, 25.1)) == ["the plant fell back after 25.1 ms of its own > 25 ms"]
    assert controller_kill_handled(row(16.0, 18.0, 18.0, None)) == ["ABS did not come back with the new controller"]
    assert kill_premise_broken(row(0.0, 18.0, 18.0)) is None  # lost at the kill's very instant: judged
    before = row(-554.27, 66.0, 66.0, None)
    assert controller_kill_handled(before) == [] and "554 ms before the kill" in kill_premise_broken(before)
    assert [m for m in timing_misses(before) if "554 ms before" in m]
    # ABS back with the new controller, judged where it had 100 cycles (0.5 s at 200 Hz) or
    # more of the stop once it served
    no_resume = ["ABS did not come back with the new controller"]
    assert controller_kill_handled(row(16.0, 18.0, 18.0, None, 0.5)) == no_resume
    late = row(16.0, 18.0, 18.0, None, 0.49)
    assert controller_kill_handled(late) == [] and "served 0.49 s before the stop ended" in restart_premise_broken(late)
    assert [m for m in timing_misses(late) if "0.49 s" in m]
    gone = row(16.0, 18.0, 18.0, None, 0.0)
    assert restart_premise_broken(gone) == "the stop had ended before the new controller served"
    assert restart_premise_broken(row(16.0, 18.0, 18.0, 1.8, 0.1)) is None  # it came back: nothing unjudged


@pytest.mark.parametrize(
    ("name", "sensor"),
    [("inertial_bias_step", "inertial"), ("wheel_sensor_stuck", "RR"), ("two_wheel_sensors_lost", "FL")],
)
def test_a_sensor_fault_is_judged_where_abs_had_the_brakes_long_enough_after_it(name: str, sensor: str) -> None:
    """The monitoring needs ABS: base braking's locked wheels hide their forces from the
    inertial check, and a frozen or zero wheel reading cannot be told from a stop while no
    other wheel turns. With less than SENSOR_JUDGED_ABS_S of ABS after the fault, not finding
    it (and what follows from finding it: the lamp, ABS off) is the host's timing miss; with
    enough, a violation. A sound sensor found faulty is a violation either way."""
    case = {case.name: case for case in CASES}[name]

    def row(steps: int, base_braking: int, found_at: float | None, sound: float | None = None) -> CaseEvidence:
        faulted = {f.sensor for f in case.sensor_faults}  # FR is sound in all three cases
        wheels = {w: found_at if w in faulted else (sound if w == "FR" else None) for w in WHEEL_SUFFIX}
        return CaseEvidence(
            rate_hz=200.0,
            timeout_cycles=3,
            plant=PlantReport(rate_hz=200.0, steps=steps, base_braking_cycles=base_braking),
            controller=ControllerReport(
                wheel_sensor_lost_at_s=tuple(wheels[w] for w in WHEEL_SUFFIX),
                inertial_fault_at_s=found_at if sensor == "inertial" else None,
            ),
            sensor_faults=case.sensor_faults,
            warning_lamp_frames=0 if found_at is None else 5,
            abs_off_frames=0 if found_at is None else 5,
        )

    check = abs_switched_off if name == "two_wheel_sensors_lost" else sensor_faults_found
    enough = 200 + int(SENSOR_JUDGED_ABS_S * 200)  # the fault at 1 s, then exactly enough ABS
    missed = check(row(enough + 100, 100, None))
    assert f"the controller did not find the {sensor} sensor's fault" in missed
    assert "the warning lamp never lit" in missed
    assert timing_misses(row(enough + 100, 100, None)) == []
    assert check(row(791, 693, None)) == []  # a CI run's host: 88 % of the stop in base braking
    assert "not judged: 0.00 s of ABS" in timing_misses(row(791, 693, None))[-1]
    assert check(row(enough + 100, 101, 1.6)) == timing_misses(row(enough + 100, 101, 1.6)) == []
    assert "0.99 s of ABS" in timing_misses(row(enough + 100, 102, None))[-1]
    assert check(row(791, 693, None, sound=1.2)) == ["the controller found the sound FR sensor faulty at 1.2 s"]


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


def _third_node_row(
    rejected: int = 600,
    drops: int | None = 0,
    valid: int = 760,
    missing: int = 0,
    bd: float = 1.01,
    unanswered: int = 0,
    lost: int = 0,
) -> CaseEvidence:
    plant = PlantReport(
        rate_hz=200.0,
        steps=760,
        missing_commands=missing,
        valid_commands=valid,
        rejections={"bad_crc": rejected},
        receive_drops=drops,
    )
    ctrl = ControllerReport(
        commands_sent=761 - unanswered,
        frames_lost_by_counter=lost,
        receive_drops=drops,
        foreign_sender_on_command_ids=600,
    )
    return CaseEvidence(
        rate_hz=200.0,
        timeout_cycles=3,
        plant=plant,
        controller=ctrl,
        third_node=ThirdNodeReport("bad-crc", {"BrakeTorqueCommand": 600}, 600),
        third_node_rate_hz=1000.0,
        bd_ratio=bd,
        warning_lamp_frames=40,
    )


def test_a_third_nodes_frames_are_judged_by_counts_and_its_stop_where_the_host_kept_the_loop_fresh() -> None:
    assert third_node_rejected(_third_node_row()) == []
    assert third_node_rejected(_third_node_row(rejected=580, drops=20)) == []  # the kernel dropped 20 (counted)
    (short,) = third_node_rejected(_third_node_row(rejected=580))
    assert "580 against 600" in short
    assert len(third_node_rejected(_third_node_row(rejected=601, drops=20))) == 1  # more than were sent
    (taken,) = third_node_rejected(_third_node_row(valid=762))
    assert "762 valid commands" in taken and "761" in taken
    assert third_node_rejected(_third_node_row(unanswered=9, lost=9, valid=752)) == []  # each lost a frame first
    (unanswered,) = third_node_rejected(_third_node_row(unanswered=9, lost=8, valid=752))
    assert "9 of 761 cycles unanswered" in unanswered
    (bd,) = third_node_rejected(_third_node_row(bd=1.021))
    assert "1.021 > 1.02" in bd and "100.0%" in bd
    assert third_node_rejected(_third_node_row(bd=1.021, missing=80)) == []  # the host made 80 commands late
    assert any("1.021 > 1.02" in m for m in timing_misses(_third_node_row(bd=1.021, missing=80)))
    assert not any("1.021" in m for m in timing_misses(_third_node_row(bd=1.021)))  # a violation there


def test_a_stop_worse_than_base_braking_is_a_fault_unless_a_node_was_held_up_or_abs_swapped() -> None:
    def row(fallbacks: int, held_up_us: float = 2000.0) -> CaseEvidence:
        plant = PlantReport(rate_hz=200.0, steps=790, fallback_episodes=fallbacks, lateness_max_us=900.0)
        ctrl = ControllerReport(latency=Latency(max_us=held_up_us))
        return CaseEvidence(
            rate_hz=200.0, timeout_cycles=3, plant=plant, controller=ctrl, bd_ratio=1.078, bd_ratio_base_braking=1.0743
        )

    (worse,) = always(row(1))
    assert "1.078 is worse than base braking (1.0743)" in worse
    assert always(row(2)) == always(row(1, held_up_us=6000.0)) == []  # ABS resumed and fell back; a node held up
    assert any("2 fallbacks" in m for m in timing_misses(row(2)))
    assert not any("worse than base braking" in m for m in timing_misses(row(1)))  # a violation there


def test_a_long_lock_is_a_fault_but_for_the_time_the_plant_was_in_base_braking() -> None:
    def row(lock_s: float, base_braking_cycles: int) -> CaseEvidence:
        plant = PlantReport(rate_hz=200.0, steps=800, base_braking_cycles=base_braking_cycles)
        return CaseEvidence(rate_hz=200.0, timeout_cycles=3, plant=plant, max_lock_s=lock_s)

    assert no_long_lock(row(0.15, 0)) == []
    (lock,) = no_long_lock(row(0.16, 0))
    assert "0.160 s" in lock
    assert no_long_lock(row(0.825, 175)) == []  # 0.875 s of the driver's torque
    assert len(no_long_lock(row(0.825, 130))) == 1  # 0.65 s of it leaves 0.175 s unexplained


def test_a_clean_stop_is_judged_against_the_bound_where_its_commands_were_fresh() -> None:
    def row(missing: int, bd: float, lost_at: float | None = None) -> CaseEvidence:
        plant = PlantReport(
            rate_hz=200.0,
            steps=750,
            missing_commands=missing,
            lateness_max_us=900.0,
            abs_lost_at_s=lost_at,
            fallback_episodes=int(lost_at is not None),
        )
        return CaseEvidence(
            rate_hz=200.0,
            timeout_cycles=3,
            plant=plant,
            controller=ControllerReport(watchdog_s=0.015, latency=Latency(max_us=2000.0)),
            bd_ratio=bd,
            sensor_silence_max_ms=6.0,
        )

    assert clean_run(row(7, 1.0199)) == []
    (bd,) = clean_run(row(7, 1.0205))  # 99.1 % fresh: judged
    assert "1.0205" in bd
    assert clean_run(row(8, 1.0205)) == []  # 98.9 % fresh: a timing figure
    assert [m for m in timing_misses(row(8, 1.0205)) if "1.0205" in m]
    assert timing_misses(row(7, 1.0205)) == []
    assert clean_bd(row(0, 1.07, lost_at=0.3), "in a clean run") == []  # it fell back: ABS lost the brakes
    assert any("fell back to base braking" in m for m in timing_misses(row(0, 1.07, lost_at=0.3)))


@needs_netns
def test_killed_nodes_are_detected_in_time_and_the_loop_recovers(matrix) -> None:
    killed = matrix[1]["plant_killed"]
    ctrl = killed["nodes"]["controller"]
    assert ctrl["runs_started"] == 2 and ctrl["passive_episodes"] >= 1 and killed["warning_lamp_frames"] > 0
    # the watchdog, 3 cycles of 5 ms: never sooner; later only by the host's late wake-ups,
    # which the controller's own figure leaves out (the raw one is a timing figure)
    assert killed["detection_ms"] >= 15.0 and ctrl["watchdog_detection_own"]["max_us"] / 1000.0 <= 25.0
    assert killed["sensor_silence_max_ms"] > 500.0  # the bus saw it: the next plant came 0.5 s later
    lost = matrix[1]["controller_killed"]
    if why := lost["not_judged"]:
        pytest.skip(f"the controller kill cannot be judged on this run: {why}")
    killed = lost["kill_episode"]  # found by the machine's clock: simulated time lags it after a slip
    assert killed["detected_after_kill_ms"] > 0.0 and lost["detection_ms"] >= 15.0  # the plant's timeout
    assert killed["after_own_s"] * 1000.0 <= 25.0 and lost["failures"] == [] and lost["holds"]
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


def test_the_dtcs_a_case_states_are_set_and_a_clean_run_sets_none_but_for_a_stall() -> None:
    """The campaign's DTC claim, on hand-made evidence: a stated DTC missing, a clean run's DTC
    (a timeout one is excused where the bus saw the plant silent past the watchdog, or a node
    was held up past a cycle), a lamp requested but never seen, a memory that could not be read."""
    fl, timeout = "C0035-31", "U0125-87"
    assert dtcs_as_stated(replace(_clean_row(lamp=40), dtcs={fl: 0xAF}, expected_dtcs=("wheel_FL_signal_lost",))) == []
    (missing,) = dtcs_as_stated(replace(_clean_row(), expected_dtcs=("wheel_FL_signal_lost",)))
    assert missing.startswith("C0035-31 (wheel speed sensor FL") and missing.endswith("was not set")
    (lamp,) = dtcs_as_stated(replace(_clean_row(), dtcs={fl: 0xAF}))
    assert lamp == "C0035-31 requested the lamp, but no status frame on the bus showed it lit"
    assert dtcs_as_stated(replace(_clean_row(), dtcs={timeout: 0x2F})) == []  # not a clean case
    assert dtcs_as_stated(replace(_clean_row(), dtcs={timeout: 0x2F}, clean=True)) == [
        "a clean run set U0125-87 (status 0x2f)"
    ]
    assert dtcs_as_stated(replace(_clean_row(silence_ms=31.0), dtcs={timeout: 0x2F}, clean=True)) == []
    assert dtcs_as_stated(replace(_clean_row(stall_ms=6.3), dtcs={timeout: 0x2F}, clean=True)) == []
    (stalled_yet_wheel,) = dtcs_as_stated(replace(_clean_row(lamp=9, silence_ms=31.0), dtcs={fl: 0xAF}, clean=True))
    assert stalled_yet_wheel == "a clean run set C0035-31 (status 0xaf)"  # a stall loses no wheel sensor
    assert dtcs_as_stated(replace(_clean_row(), dtc_error="no response on 0x7e8 within 3 s")) == [
        "the DTCs could not be read: no response on 0x7e8 within 3 s"
    ]


@needs_netns
def test_each_case_sets_the_dtcs_it_states_read_by_a_tester(matrix) -> None:
    """After each stop a tester (udsoncan) read the controller's DTC memory, cleared before the
    case: every case's stated DTCs are there, with the status a fault in one stop gives."""
    full = matrix[1]
    for case in CASES:
        row = full[case.name]
        for fault in case.dtcs:
            code = DTC_BY_FAULT[fault].code
            assert row["dtcs"].get(code, 0) & FAILED_SINCE_CLEAR, (case.name, code, row["dtcs"])
    assert full["wheel_sensor_dropout"]["dtcs"]["C0035-31"] == 0xAF  # failed, pending, confirmed, lamp
    assert full["flood_bad_crc"]["dtcs"]["U1003-83"] == 0x27  # pending: a bus-integrity DTC needs 2 stops


def test_a_lamp_a_fallback_or_a_lock_in_a_clean_run_needs_a_stalled_node() -> None:
    assert clean_run_faults(_clean_row()) == []
    assert clean_run_faults(_clean_row(lamp=2, silence_ms=31.0)) == []  # the bus saw the plant silent
    assert clean_run_faults(_clean_row(lost_at=0.7, stall_ms=6.3)) == []  # a cycle late: too old to apply
    (lamp,) = clean_run_faults(_clean_row(lamp=2, silence_ms=8.5))
    assert "8.5 ms" in lamp and "15 ms" in lamp
    (fallback,) = clean_run_faults(_clean_row(lost_at=0.7, stall_ms=4.5))
    assert "0.7 s" in fallback and "4.5 ms against 5 ms" in fallback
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
    # the guest's loop had already lost ABS (no kill to see), or the new controller took
    # longer to start than the stop had left (19 s once)
    if why := lost["not_judged"]:
        pytest.skip(f"vcan-vm's controller kill cannot be judged on this run: {why}")
    # the episode the kill caused, found by the machine's clock: on the guest's slow CPU the
    # plant's schedule slips and its simulated time lags the wall clock
    killed = lost["kill_episode"]
    assert killed is not None and killed["detected_after_kill_ms"] > 0.0
    assert killed["regained_at_s"] is not None and lost["failures"] == []  # the new controller took over


# --- the contract against a broken or malicious node (issue: the contract holds) -----------------


@needs_netns
@pytest.mark.parametrize(
    ("name", "cause"), [("run_control_replayed", "start_mid_run"), ("run_control_spoofed", "reset_mid_run")]
)
def test_a_run_control_frame_mid_stop_is_turned_away_and_the_stop_is_the_clean_one(
    matrix, name: str, cause: str
) -> None:
    row = matrix[1][name]
    ctrl, third = row["nodes"]["controller"], row["nodes"]["third_node"]
    assert row["holds"], row["violations"]
    assert third["sent"].get("RunControl", 0) > 0 and ctrl["runs_started"] == 1
    assert ctrl["run_control_rejected"][cause] + (ctrl["receive_drops"] or 0) >= third["sent"]["RunControl"]
    assert ctrl["control_period_s"] == 0.005


@needs_netns
def test_a_forged_command_stream_is_reported_exposed_never_passed(matrix) -> None:
    """Without authentication a forger with the DBC is the controller to every check: the row
    says so and what it did, and the campaign's exit says so (3, unless a claim broke: 1)."""
    _, full, returncode = matrix
    row = full["forged_commands"]
    assert row["exposed"] and "E2E is not authentication" in row["exposed"][0]
    assert returncode in (1, 3)


@needs_netns
def test_a_sensor_outage_past_the_counters_span_resynchronises_the_clock_by_time(matrix) -> None:
    row = matrix[1]["sensor_outage_20"]
    ctrl = row["nodes"]["controller"]
    assert row["holds"], row["violations"]
    assert ctrl["resynchronised_after_silence"]["cycles"] >= 1


@needs_netns
def test_a_lost_driver_demand_makes_the_controller_passive_and_the_plant_brake_on_the_drivers_own(matrix) -> None:
    row = matrix[1]["driver_demand_lost"]
    assert row["holds"], row["violations"]
    assert row["nodes"]["controller"]["driver_demand"]["stale_episodes"] >= 1
    assert row["nodes"]["plant"]["abs_lost_at_s"] is not None


def _contract_row(**ctrl: object) -> CaseEvidence:
    plant = PlantReport(rate_hz=200.0, steps=748, valid_commands=749)
    third = ThirdNodeReport("replay-start", {"RunControl": 40}, 40)
    controller = {
        "run_control_rejected": {"start_mid_run": 40},
        "runs_started": 1,
        "control_period_s": 0.005,
        "commands_sent": 749,
        "resynchronised_cycles": 1,
        "clock_s": 3.74,
        "driver_demand_stale_episodes": 1,
    }
    return CaseEvidence(
        rate_hz=200.0,
        timeout_cycles=3,
        plant=plant,
        controller=ControllerReport(**{**controller, **ctrl}),  # type: ignore[arg-type]
        third_node=third,
        warning_lamp_frames=10,
        bd_ratio=1.0075,
        bd_ratio_base_braking=1.074,
    )


def test_run_control_mid_stop_is_judged_by_what_the_controller_turned_away() -> None:
    assert run_control_ignored(_contract_row()) == []
    (acted,) = run_control_ignored(_contract_row(run_control_rejected={"start_mid_run": 39}, runs_started=1))
    assert "39 of 40" in acted
    assert any("2 runs" in v for v in run_control_ignored(_contract_row(runs_started=2)))  # today's code: restarted
    assert any("2 ms" in v for v in run_control_ignored(_contract_row(control_period_s=0.002)))


def test_an_outage_is_judged_by_the_controllers_clock_against_the_plants() -> None:
    assert outage_resynchronised(_contract_row()) == []
    # the counter alone: 20 cycles read as 4, the clock 16 cycles (80 ms) short
    (short,) = outage_resynchronised(_contract_row(clock_s=3.66))
    assert "3.6600 s, the plant's at 3.7400 s" in short
    assert len(outage_resynchronised(_contract_row(resynchronised_cycles=0))) == 1


def test_a_stale_demand_is_judged_by_the_controllers_verdict_and_the_plants_fallback() -> None:
    fell_back = replace(_contract_row(), plant=PlantReport(rate_hz=200.0, steps=748, abs_lost_at_s=1.25))
    assert stale_demand_handled(fell_back) == []
    (never,) = stale_demand_handled(replace(fell_back, controller=ControllerReport(driver_demand_stale_episodes=0)))
    assert "never found" in never  # today's code: the last demand kept, however old
    (no_fallback,) = stale_demand_handled(_contract_row())
    assert "never fell back" in no_fallback


def test_a_forger_is_always_an_exposure_and_its_effect_is_stated() -> None:
    forged = replace(_contract_row(), third_node=ThirdNodeReport("forge", {"BrakeTorqueCommand": 400}, 400))
    (exposed,) = forgery_exposure(forged)
    assert "400 forged commands" in exposed and "BD/BD_min 1.0075" in exposed
    worse = replace(forged, bd_ratio=1.93)
    assert "worse than locked wheels" in forgery_exposure(worse)[0]
    assert forgery_exposure(_contract_row()) == []  # no forged command sent


@needs_netns
@pytest.mark.parametrize("fd", [False, True], ids=["classic", "fd"])
def test_with_secoc_every_forged_or_replayed_frame_is_turned_away_and_the_stop_is_the_clean_one(
    tmp_path_factory: pytest.TempPathFactory, fd: bool
) -> None:
    p, full = secoc_campaign(str(tmp_path_factory.mktemp("faults-secoc")), fd)
    assert p.stdout, p.stderr[-3000:]
    assert p.returncode == 0 or any(row["timing_misses"] for row in full.values()), p.stdout[-2000:]
    forged = full["forged_commands"]
    assert forged["holds"] and not forged["exposed"], forged["violations"]
    plant = forged["nodes"]["plant"]
    turned_away = sum(plant["secoc"]["rejections"].values()) + plant["secoc"]["pending"]
    assert turned_away + (plant["receive_drops"] or 0) >= forged["nodes"]["third_node"]["sent_total"] > 0
    if fd:  # the forger sends secured FD frames as the genuine ones are: their MACs fail
        assert plant["secoc"]["rejections"]["bad_mac"] > 0
    for name in ("run_control_replayed", "run_control_spoofed", "stale_replay"):
        assert full[name]["holds"], (name, full[name]["violations"])
    assert "secret" not in p.stderr and "0001020304" not in p.stdout + p.stderr  # the key is never shown
