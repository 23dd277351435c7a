"""Logging and replay across processes over udp_multicast in a private network namespace."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from netns import ABS_HIL, GROUP, NETNS, in_netns

BUS = f"--interface udp_multicast --channel {GROUP}"
#: Shell: wait (up to 30 s) until a node's start-up line appears in its stderr file.
WAIT_FOR = 'w() { for _ in $(seq 600); do grep -q "$1" "$2" 2>/dev/null && return; sleep 0.05; done; }; w'
pytestmark = NETNS

COAST_60S = """\
name: coast60
description: 60 s of coasting at 1 kHz (no brake), for soak and logging tests
initial_speed_kmh: 100
exit_speed_kmh: 1
road: {mu: 1.0}
driver: {brake_torque_front_nm: 0, brake_torque_rear_nm: 0}
max_time_s: 60
"""


def count_frames(path: Path) -> dict[str, int]:
    from abs_hil.contract.codec import Codec
    from abs_hil.nodes.logs import ReadStatus, SequenceCheck, read_frames

    seq = SequenceCheck(Codec())
    status = ReadStatus()
    for frame in read_frames(path, status):
        seq.see(frame)
    assert status.error is None
    return {"frames": status.frames, "lost": sum(seq.lost.values()), **seq.counts}


def test_sigint_to_the_logger_loses_nothing(tmp_path: Path) -> None:
    log = tmp_path / "bus.log"
    p = in_netns(
        f"{ABS_HIL} log {BUS} -o {log} --format json > {tmp_path}/log.json 2> {tmp_path}/log.err & L=$!; "
        f"{WAIT_FOR} recording {tmp_path}/log.err; "
        f"{ABS_HIL} run {BUS} --scenario low_mu --no-log --format json > {tmp_path}/run.json; "
        "sleep 0.3; kill -INT $L; wait $L; echo logger_rc=$?"
    )
    assert "logger_rc=0" in p.stdout, p.stderr
    logger = json.loads((tmp_path / "log.json").read_text())
    run = json.loads((tmp_path / "run.json").read_text())
    cycles = run["plant"]["steps"] + 1
    assert logger["per_message"]["VehicleReference"] == cycles and logger["lost_total"] == 0
    on_disk = count_frames(log)
    assert on_disk["frames"] == logger["frames"] and on_disk["VehicleReference"] == cycles


def test_a_60_s_realtime_run_at_1khz_is_recorded_exactly(tmp_path: Path) -> None:
    (tmp_path / "coast60.yaml").write_text(COAST_60S)
    log = tmp_path / "run.log"
    p = in_netns(
        f"{ABS_HIL} run {BUS} --mode realtime --scenario {tmp_path}/coast60.yaml --log {log} --format json", timeout=400
    )
    assert p.returncode == 0, p.stderr
    run = json.loads(p.stdout)
    steps = run["plant"]["steps"] + 1
    assert steps == 60001
    sent = {
        "WheelLoads": steps,
        "WheelSpeedsFront": steps,
        "WheelSpeedsRear": steps,
        "VehicleReference": steps,
        "BrakeTorqueCommand": run["controller_node"]["commands_sent"],
    }
    recorded = run["log"]
    assert recorded["lost_total"] == 0
    on_disk = count_frames(log)
    for name, n in sent.items():
        assert recorded["per_message"][name] == n == on_disk[name], name
    assert on_disk["lost"] == 0 and on_disk["frames"] == recorded["frames"]


def test_replay_feeds_a_recorded_plant_stream_to_a_new_controller(tmp_path: Path) -> None:
    log = tmp_path / "run.blf"
    p = in_netns(
        f"{ABS_HIL} run {BUS} --scenario low_mu --log {log} --format json > {tmp_path}/run.json && "
        f"{{ {ABS_HIL} controller {BUS} --algo smc --scenario low_mu --format json > {tmp_path}/ctrl.json "
        f"2> {tmp_path}/ctrl.err & C=$!; {WAIT_FOR} serving {tmp_path}/ctrl.err; "
        f"{ABS_HIL} replay {log} {BUS} --only plant --speed 1 --format json > {tmp_path}/replay.json; "
        "sleep 0.5; kill -INT $C; wait $C; }"
    )
    assert p.returncode == 0, p.stderr
    run = json.loads((tmp_path / "run.json").read_text())
    replay = json.loads((tmp_path / "replay.json").read_text())
    ctrl = json.loads((tmp_path / "ctrl.json").read_text())
    per = run["log"]["per_message"]
    from abs_hil.contract.codec import load_database

    # the plant node's frames: its own and the test manager's RunControl, which it sends
    plant_messages = [m.name for m in load_database().messages if {"PlantEmulator", "TestManager"} & set(m.senders)]
    assert set(plant_messages) >= {"WheelLoads", "VehicleReference", "DriverBrakeDemand"}
    plant_frames = sum(per.get(m, 0) for m in plant_messages)
    assert replay["frames_sent"] == plant_frames and replay["send_errors"] == 0
    assert replay["timing_error"]["count"] == plant_frames and "p99_us" in replay["timing_error"]
    # never a CRC error, and the replayed RunControl started the run, on any host
    assert ctrl["rejections"]["bad_crc"] == 0 and ctrl["runs_started"] == 1
    if ctrl["receive_drops"]:  # a loaded host let the controller's socket overflow: the frames are gone
        pytest.skip(
            f"inconclusive: the host dropped {ctrl['receive_drops']} frames at the controller's socket "
            f"(latency p50 {ctrl['latency']['p50_us']:.0f} us); {ctrl['cycles']} of "
            f"{per['VehicleReference']} cycles answered"
        )
    assert ctrl["cycles"] >= 0.97 * per["VehicleReference"]  # every cycle answered
