"""The fault injector: the seeded fault model, and the gateway between two buses."""

from __future__ import annotations

import json
from pathlib import Path

import can
import pytest
from netns import ABS_HIL, in_netns, needs_netns

from abs_hil.inject import FaultModel, FaultSpec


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
    b = "--interface udp_multicast --channel 239.74.163.3 --bus-option port=43114"
    wait = 'w() { for _ in $(seq 600); do grep -q "$1" "$2" 2>/dev/null && return; sleep 0.05; done; }'
    p = in_netns(
        f"cd {tmp_path}; {wait}; "
        f"{ABS_HIL} controller {b} --scenario low_mu --control-period 0.005 --format json > c.json 2> c.err & C=$!; "
        f"{ABS_HIL} inject --a udp_multicast:239.74.163.2 --b udp_multicast:239.74.163.3,port=43114 "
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
    assert ctrl["rejections"]["bad_crc"] == inj["a_to_b"]["corrupted"]
    assert plant["rejections"]["bad_crc"] <= inj["b_to_a"]["corrupted"]
    assert plant["rejections"]["bad_crc"] >= inj["b_to_a"]["corrupted"] - 3  # sent after the plant stopped
    assert inj["a_to_b"]["sent"] == inj["a_to_b"]["received"]
