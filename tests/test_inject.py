"""The fault injector: the seeded fault model, and the gateway between two buses."""

from __future__ import annotations

import json
import sys
import threading
import time
from collections import Counter
from pathlib import Path

import can
import pytest
from netns import ABS_HIL, in_netns, needs_netns

from abs_hil.contract import codec as c
from abs_hil.contract.codec import Codec
from abs_hil.contract.messages import Truth
from abs_hil.nodes.controller_node import LISTEN
from abs_hil.tools.inject import FaultModel, FaultSpec
from abs_hil.tools.intruder import WIRE_BURST_S, Intruder


def frames(n: int) -> list[can.Message]:
    return [can.Message(arbitration_id=0x100, data=bytes([i % 256] * 8), is_extended_id=False) for i in range(n)]


def run_model(spec: FaultSpec, n: int = 2000) -> tuple[FaultModel, list[list[tuple[float, can.Message]]]]:
    model = FaultModel(spec)
    return model, [model.plan(f, i * 0.001) for i, f in enumerate(frames(n))]


def test_no_faults_forwards_every_frame_at_once() -> None:
    model, plans = run_model(FaultSpec())
    assert all(len(p) == 1 and p[0][0] == 0.0 for p in plans)
    assert model.counts == {"received": 2000}


def test_the_model_is_seeded_and_repeatable() -> None:
    spec = FaultSpec(drop=0.1, duplicate=0.1, corrupt=0.1, reorder=0.1, jitter_s=0.002, seed=7)
    _, a = run_model(spec)
    _, b = run_model(spec)
    assert [[(d, bytes(f.data)) for d, f in p] for p in a] == [[(d, bytes(f.data)) for d, f in p] for p in b]


def test_drop_and_burst() -> None:
    model, plans = run_model(FaultSpec(drop=0.1, burst_s=0.05, burst_at_s=1.0))
    assert model.counts["dropped_burst"] == 50 and all(plans[k] == [] for k in range(1000, 1050))
    assert 0.07 < model.counts["dropped"] / 1950 < 0.13
    assert sum(len(p) for p in plans) == 2000 - model.counts["dropped"] - 50


def test_corrupt_flips_exactly_one_bit() -> None:
    model, plans = run_model(FaultSpec(corrupt=0.5))
    flipped = 0
    for i, plan in enumerate(plans):
        original = bytes([i % 256] * 8)
        diff = sum(bin(a ^ b).count("1") for a, b in zip(plan[0][1].data, original, strict=True))
        assert diff in (0, 1)
        flipped += diff
    assert flipped == model.counts["corrupted"] > 800


def test_corrupted_frames_are_counted_by_id() -> None:
    model = FaultModel(FaultSpec(corrupt=0.3, seed=5))
    flipped: Counter[int] = Counter()
    for i in range(3000):
        frame = can.Message(arbitration_id=0x100 + i % 3, data=bytes(8), is_extended_id=False)
        for _, out in model.plan(frame, i * 0.001):
            flipped[out.arbitration_id] += any(out.data)
    assert model.corrupted_ids == flipped and min(flipped.values()) > 200 and set(flipped) == {0x100, 0x101, 0x102}


def test_duplicate_delay_jitter_and_reorder() -> None:
    model, plans = run_model(FaultSpec(duplicate=1.0, delay_s=0.003, jitter_s=0.002))
    assert all(len(p) == 2 and 0.003 <= p[0][0] <= 0.005 for p in plans)
    assert model.counts["duplicated"] == 2000
    model = FaultModel(FaultSpec(reorder=1.0, seed=1))
    f = frames(4)
    assert model.plan(f[0], 0.0) == []  # held back
    assert [bytes(x.data)[0] for _, x in model.plan(f[1], 0.001)] == [1, 0]  # the next one overtakes it
    assert [bytes(x.data)[0] for _, x in model.release_held()] == []


@pytest.mark.parametrize("bad", [FaultSpec(drop=1.5), FaultSpec(delay_s=-1.0)])
def test_bad_fault_specs_are_refused(bad: FaultSpec) -> None:
    with pytest.raises(ValueError):
        bad.check()


@needs_netns
def test_gateway_between_plant_and_controller_corrupt_frames_are_all_rejected(tmp_path: Path) -> None:
    """Plant on one udp_multicast group, controller on another, the injector between them
    corrupting 2 % of frames both ways: every corrupted frame is rejected, none applied."""
    a = "--interface udp_multicast --channel 239.74.163.2"
    b = "--interface udp_multicast --channel 239.74.163.3 --bus-kwargs port=43114"
    wait = 'w() { for _ in $(seq 600); do grep -q "$1" "$2" 2>/dev/null && return; sleep 0.05; done; }'
    p = in_netns(
        f"cd {tmp_path}; {wait}; "
        f"{ABS_HIL} controller {b} --scenario low_mu --control-period 0.005 --format json > c.json 2> c.err & C=$!; "
        f"{ABS_HIL} inject --a-interface udp_multicast --a-channel 239.74.163.2 "
        "--b-interface udp_multicast --b-channel 239.74.163.3 --b-bus-kwargs port=43114 "
        "--corrupt 0.02 --seed 3 --format json > i.json 2> i.err & I=$!; "
        "w serving c.err; w injecting i.err; "
        f"{ABS_HIL} plant {a} --scenario low_mu --mode realtime --rate 200 --command-timeout 0.05 "
        "--format json > p.json; "
        "sleep 0.3; kill -INT $C; wait $C; kill -INT $I; wait $I"
    )
    assert p.returncode == 0, p.stderr
    ctrl = json.loads((tmp_path / "c.json").read_text())
    inj = json.loads((tmp_path / "i.json").read_text())
    plant = json.loads((tmp_path / "p.json").read_text())["plant"]
    assert inj["a_to_b"]["corrupted"] > 10 and inj["b_to_a"]["corrupted"] > 2
    taken = {f"0x{frame_id:03X}" for frame_id in ctrl["receives"].values()}
    towards_it = sum(n for key, n in inj["corrupted_ids"]["a_to_b"].items() if key in taken)
    assert ctrl["rejections"]["bad_crc"] == towards_it
    assert sum(inj["corrupted_ids"]["a_to_b"].values()) == inj["a_to_b"]["corrupted"]
    assert set(ctrl["receives"]) == set(LISTEN) - set(c.TRUTH_MESSAGES)  # an ECU never wakes for the truth
    assert plant["rejections"]["bad_crc"] <= inj["b_to_a"]["corrupted"]
    assert plant["rejections"]["bad_crc"] >= inj["b_to_a"]["corrupted"] - 3  # sent after the plant stopped
    assert inj["a_to_b"]["sent"] == inj["a_to_b"]["received"]


@pytest.mark.parametrize(
    ("kind", "messages", "cause"),
    [
        ("bad-crc", ("BrakeTorqueCommand", "WheelSpeedsFront"), "bad_crc"),
        ("wrong-dlc", ("BrakeTorqueCommand",), "wrong_dlc"),
        ("out-of-range", ("BrakeTorqueCommand", "WheelSpeedsFront", "ValveModeCommand"), "out_of_range"),
    ],
)
def test_a_third_nodes_bad_frames_are_each_rejected_for_their_cause(kind: str, messages: tuple, cause: str) -> None:
    channel = f"intruder-{kind}"
    with can.Bus(interface="virtual", channel=channel) as tx, can.Bus(interface="virtual", channel=channel) as rx:
        intruder = Intruder(tx, Codec(), kind, messages, rate_hz=2000.0, seed=1)
        intruder.run(threading.Event(), duration_s=0.2)
        codec, decoded = Codec(), 0
        while (frame := rx.recv(timeout=0.05)) is not None:
            decoded += codec.decode(frame) is not None
    summary = intruder.summary()
    assert summary["sent_total"] > 100 and set(summary["sent"]) == set(messages)
    assert decoded == 0 and codec.rejections[cause] == summary["sent_total"] == codec.rejected


def test_foreign_frames_and_replays() -> None:
    with (
        can.Bus(interface="virtual", channel="intruder-x") as tx,
        can.Bus(interface="virtual", channel="intruder-x") as rx,
    ):
        flood = Intruder(tx, Codec(), "foreign", (), rate_hz=5000.0)
        flood.run(threading.Event(), duration_s=0.2)
        codec = Codec()
        while (frame := rx.recv(timeout=0.05)) is not None:
            assert codec.decode(frame) is None
        assert codec.foreign == flood.summary()["sent_total"] > 500 and codec.rejected == 0
    with (
        can.Bus(interface="virtual", channel="replay") as node,
        can.Bus(interface="virtual", channel="replay") as attacker,
        can.Bus(interface="virtual", channel="replay") as rx,
    ):
        replay = Intruder(attacker, Codec(), "replay", ("WheelSpeedsFront",), rate_hz=1.0, replay_delay_s=0.005)
        stop = threading.Event()
        thread = threading.Thread(target=replay.run, args=(stop,))
        thread.start()
        time.sleep(0.1)
        sender = Codec()
        for step in range(20):  # the genuine sender, 1 ms apart
            node.send(c.sensor_frames(sender, step, (50.0,) * 4, (-9.0, 0.0), 0.0, Truth(15.0, -9.0, (3000.0,) * 4))[2])
            time.sleep(0.001)
        time.sleep(0.1)
        stop.set()
        thread.join()
        codec, genuine = Codec(), 0
        while (frame := rx.recv(timeout=0.05)) is not None:
            genuine += codec.decode(frame) is not None
    assert replay.summary()["sent_total"] == 20
    assert replay.summary()["replay_age_max_ms"] >= 5.0  # each replayed at least its delay after it was sent
    assert codec.rejected >= 20 and genuine <= 20  # a stale frame is never accepted


def test_a_third_node_behind_its_rate_catches_up_at_wire_speed_not_in_one_burst() -> None:
    with can.Bus(interface="virtual", channel="wire") as tx, can.Bus(interface="virtual", channel="wire") as rx:
        flood = Intruder(tx, Codec(), "foreign", (), rate_hz=5000.0, bitrate=500_000.0)
        assert flood.frame_time_s == 111 / 500_000.0  # an 8-byte standard frame without stuffing
        flood._send_paced(due=10_000, now=100.0)  # 2 s behind, on a wire idle for long
        burst = sum(flood.sent.values())
        assert burst == int(WIRE_BURST_S / flood.frame_time_s) + 1 == 5
        flood._send_paced(due=10_000, now=100.0)  # the wire is busy until after now
        assert sum(flood.sent.values()) == burst
        for k in range(1, 101):  # then waking every millisecond for 0.1 s: the wire's rate
            flood._send_paced(due=10_000, now=100.0 + k * 0.001)
        caught_up = sum(flood.sent.values()) - burst
        assert abs(caught_up - 0.1 / flood.frame_time_s) <= 1
        received = 0
        while rx.recv(timeout=0.0) is not None:
            received += 1
        assert received == sum(flood.sent.values())


def test_a_third_node_told_when_sends_from_then_into_the_next_run_only() -> None:
    """``--at``: nothing before a run starts on the bus (a RunControl start), then its frames
    from that long into the run, for its duration: within the stop however long the node
    itself took to start."""
    with (
        can.Bus(interface="virtual", channel="at") as tx,
        can.Bus(interface="virtual", channel="at") as plant,
        can.Bus(interface="virtual", channel="at") as rx,
    ):
        intruder = Intruder(tx, Codec(), "bad-crc", ("BrakeTorqueCommand",), rate_hz=1000.0)
        thread = threading.Thread(target=intruder.run, args=(threading.Event(), 0.1, 0.2))
        thread.start()
        sender = Codec()
        plant.send(sender.encode("RunControl", {"Command": c.RUN_COMMANDS["stop"], "RunId": 1, "CyclePeriod": 5000}))
        time.sleep(0.3)
        assert sum(intruder.sent.values()) == 0  # a stop is no start, and nothing came before
        started = time.time()
        plant.send(sender.encode("RunControl", {"Command": c.RUN_COMMANDS["start"], "RunId": 2, "CyclePeriod": 5000}))
        thread.join(5.0)
        assert not thread.is_alive()
        stamps = []
        while (frame := rx.recv(timeout=0.05)) is not None:
            if frame.arbitration_id == sender.frame_id("BrakeTorqueCommand"):
                stamps.append(frame.timestamp - started)
    assert len(stamps) == intruder.summary()["sent_total"] > 50
    assert min(stamps) >= 0.2 and max(stamps) < 0.2 + 0.1 + 0.05  # from 0.2 s into the run, for 0.1 s


def test_a_replaying_third_node_told_when_resends_nothing_it_heard_before_then() -> None:
    """What came between the run's start and ``--at`` is not replayed (it would be that old)."""
    with (
        can.Bus(interface="virtual", channel="at-replay") as node,
        can.Bus(interface="virtual", channel="at-replay") as attacker,
    ):
        replay = Intruder(attacker, Codec(), "replay", ("WheelSpeedsFront",), rate_hz=1.0, replay_delay_s=0.005)
        thread = threading.Thread(target=replay.run, args=(threading.Event(), 0.3, 0.2))
        thread.start()
        sender = Codec()
        node.send(sender.encode("RunControl", {"Command": c.RUN_COMMANDS["start"], "RunId": 1, "CyclePeriod": 5000}))

        def wheel_frames(first: int) -> None:
            for step in range(first, first + 10):
                frames = c.sensor_frames(sender, step, (50.0,) * 4, (-9.0, 0.0), 0.0, Truth(15.0, -9.0, (3000.0,) * 4))
                node.send(frames[2])
                time.sleep(0.005)

        wheel_frames(0)  # within the first 0.2 s: heard before the node sends
        time.sleep(0.25)
        wheel_frames(10)  # while it sends
        thread.join(5.0)
    assert replay.summary()["sent_total"] == 10 and replay.summary()["replay_age_max_ms"] < 100.0


RECEIVE_DROPS = """
import can
from abs_hil.nodes.bus import receive_drops
tx = can.Bus(interface="udp_multicast", channel="239.74.163.9", fd=False)
rx = can.Bus(interface="udp_multicast", channel="239.74.163.9", fd=False)
for k in range(20000):
    tx.send(can.Message(arbitration_id=0x100, data=k.to_bytes(8, "little"), is_extended_id=False))
got = 0
while rx.recv(timeout=0.2) is not None:
    got += 1
print(got, receive_drops(rx), receive_drops(can.Bus(interface="virtual", channel="x")))
"""


@needs_netns
def test_a_node_behind_a_flood_counts_the_frames_its_kernel_dropped(tmp_path: Path) -> None:
    """``receive_drops``: a udp_multicast node that read nothing while 20000 frames came gets
    what its receive buffer held; the kernel's count is the rest, to the frame."""
    (tmp_path / "drops.py").write_text(RECEIVE_DROPS)
    p = in_netns(f"{sys.executable} {tmp_path / 'drops.py'}")
    assert p.returncode == 0, p.stderr[-2000:]
    got, drops, virtual = p.stdout.split()
    assert int(drops) > 0 and int(got) + int(drops) == 20000 and virtual == "None"


@needs_netns
def test_the_readme_gateway_example_gives_a_controller_at_the_plants_cycle(tmp_path: Path) -> None:
    """The recipe in docs/faults.md as written (controller at its defaults, a gateway with losses,
    corruption and jitter, a 200 Hz plant): the controller takes the plant's 5 ms cycle from
    RunControl, so its watchdog does not trip between cycles (it went passive in 771 of 774
    cycles when it kept its own 1 ms)."""
    a = "--interface udp_multicast --channel 239.74.163.2"
    b = "--interface udp_multicast --channel 239.74.163.3 --bus-kwargs port=43114"
    wait = 'w() { for _ in $(seq 600); do grep -q "$1" "$2" 2>/dev/null && return; sleep 0.05; done; }'
    p = in_netns(
        f"cd {tmp_path}; {wait}; "
        f"{ABS_HIL} controller {b} --format json > c.json 2> c.err & C=$!; "
        f"{ABS_HIL} inject --a-interface udp_multicast --a-channel 239.74.163.2 "
        "--b-interface udp_multicast --b-channel 239.74.163.3 --b-bus-kwargs port=43114 "
        "--corrupt 0.02 --drop 0.01 --jitter 2 --format json > i.json 2> i.err & I=$!; "
        "w serving c.err; w injecting i.err; "
        f"{ABS_HIL} plant {a} --scenario high_mu --mode realtime --rate 200 --format json > p.json; "
        "sleep 0.3; kill -INT $C; wait $C; kill -INT $I; wait $I"
    )
    assert p.returncode == 0, p.stderr
    ctrl = json.loads((tmp_path / "c.json").read_text())
    plant = json.loads((tmp_path / "p.json").read_text())
    assert ctrl["control_period_s"] == 0.005 and ctrl["watchdog_s"] == pytest.approx(0.015)
    assert ctrl["runs_started"] == 1 and ctrl["cycles"] >= 0.5 * plant["plant"]["steps"]
    assert ctrl["passive_episodes"] < 0.1 * ctrl["cycles"]
    assert not plant["wheel_lock"] or plant["plant"]["abs_lost_at_s"] is not None
