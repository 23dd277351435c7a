"""``abs-hil bench --quick`` runs on a fresh machine and reports every section. Figures are
checked for sense (positive, consistent), never against a time: the machines are noisy."""

from __future__ import annotations

import json
import math
import subprocess
import sys
import threading

import can
import pytest
from netns import ROOT, needs_netns

from abs_hil.contract.codec import Codec
from abs_hil.tools import echo as echo_tool
from conftest import HandClock

ECHO = (sys.executable, "-m", "abs_hil", "echo")


@needs_netns
def test_bench_quick_reports_every_section_with_its_ratio() -> None:
    p = subprocess.run(
        [sys.executable, "-m", "abs_hil", "bench", "--quick", "--format", "json"],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=600,
    )
    assert p.returncode == 0, p.stderr[-2000:]
    r = json.loads(p.stdout)
    assert r["machine"]["cpus"] >= 1 and r["quick"]
    for row in r["offline"]:
        assert row["x_real_time"] > 0 and row["ratio_to_target"] == round(row["x_real_time"] / 50.0, 2)
    assert {row["actuator"] for row in r["offline"]} == {"ideal", "lag", "hydraulic"}
    sweep = r["sweep"]
    assert "error" not in sweep, sweep
    assert sweep["stops"] == 16 and sweep["stops_per_s_plain_loop"] > 0 and sweep["stops_per_s_sweep_2_workers"] > 0
    assert sweep["speedup_2_workers"] > 0 and sweep["cluster_start_s"] > 0
    assert r["codec"]["rejected"] == 0 and r["codec"]["decode_check_frames_per_s"] > 0
    assert r["decode_log"]["frames"] == 100_000 and r["decode_log"]["peak_rss_mb"] > 0
    for name in ("loop_1khz", "loop_1khz_fifo", "loop_2khz_fifo"):
        loop = r[name]
        assert "error" not in loop, loop
        assert loop["cycles"] > 1000 and loop["latency_p50_us"] <= loop["latency_p99_us"] <= loop["latency_max_us"]
        assert 0.0 <= loop["missed_pct"] <= 100.0
    for name in ("loop_vs_echo_udp", "loop_vs_echo_virtual"):
        ab = r[name]
        assert "error" not in ab, ab
        assert ab["rounds"] == 2 and len(ab["rounds_echo"]) == len(ab["rounds_loop"]) == 2
        for key, short in (("latency_p99_us", "latency_p99"), ("missed_pct", "missed")):
            loop, echo = ab["loop"][key], ab["echo"][key]
            assert ab["ratio"][short] == (round(loop / echo, 2) if echo else None)
        assert all(row["cycles"] > 1000 for row in ab["rounds_echo"] + ab["rounds_loop"])
    for name in ("lockstep_virtual", "lockstep_udp"):
        lockstep = r[name]
        assert "error" not in lockstep, lockstep
        assert lockstep["x_real_time"] > 0 and lockstep["ratio_to_target"] > 0
        assert lockstep["echo_x_real_time"] > 0
        assert lockstep["ratio_to_echo"] == round(lockstep["x_real_time"] / lockstep["echo_x_real_time"], 3)


def echo(*argv: str) -> dict:
    """``abs-hil echo ARGV --format json`` on a fresh interpreter; its JSON."""
    p = subprocess.run([*ECHO, *argv, "--format", "json"], capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert p.returncode == 0, p.stderr[-2000:]
    return json.loads(p.stdout)


def test_the_lockstep_echo_answers_every_cycle() -> None:
    """In lockstep each cycle waits for its answer (up to the plant node's 1 s): none is missed."""
    r = echo("both", "--interface", "virtual", "--channel", "echo_lk", "--mode", "lockstep", "--seconds", "0.5")
    assert r["plant"]["cycles"] == r["controller"]["answered"] == 500 and r["plant"]["missing_commands"] == 0
    assert r["plant"]["x_real_time"] > 0


def test_the_echo_answers_every_cycle_it_is_counted_for() -> None:
    """Plant and controller echo as threads on the virtual bus: each cycle is published, and
    every cycle the plant counts as answered was answered by the controller."""
    r = echo("both", "--interface", "virtual", "--channel", "echo_test", "--rate", "500", "--seconds", "1")
    plant, controller = r["plant"], r["controller"]
    assert plant["cycles"] == 500
    assert plant["cycles"] - plant["missing_commands"] <= controller["answered"] <= plant["cycles"]
    assert controller["latency"]["count"] == controller["answered"] > 0


#: A poll on the hand clock takes 2^-17 s (7.6 us), exactly representable.
POLL_S = 2.0**-17


class ScriptedBus:
    """Stands in for a bus on a hand clock: a receive without waiting moves it by POLL_S, a
    waiting one to the next frame due (or by its timeout); it records each receive's timeout."""

    def __init__(self, clock: HandClock, due: list[tuple[float, can.Message]], stop: threading.Event) -> None:
        self.clock, self.due, self.stop, self.timeouts = clock, due, stop, []
        self.sent: list[can.Message] = []

    def send(self, msg: can.Message) -> None:
        self.sent.append(msg)

    def recv(self, timeout: float) -> can.Message | None:
        self.timeouts.append(timeout)
        if len(self.timeouts) > 2000:
            self.stop.set()
        if self.due and self.due[0][0] <= self.clock.now + (timeout or POLL_S):
            at, msg = self.due.pop(0)
            self.clock.now = max(self.clock.now, at)
            msg.timestamp = self.clock.now
            return msg
        self.clock.now += timeout or POLL_S
        return None


@pytest.mark.parametrize("poll_after_s", [0.0, 300e-6])
def test_the_lockstep_echo_controller_polls_for_spin_after_each_answer(
    monkeypatch: pytest.MonkeyPatch, poll_after_s: float
) -> None:
    """As the controller node does for a lockstep plant: after each answer it polls for
    ``--spin`` (a lockstep plant's next cycle follows at once), then sleeps; without a spin it
    only ever sleeps."""
    clock, stop = HandClock(100.0), threading.Event()
    monkeypatch.setattr(echo_tool, "time", clock)
    frames, _ = echo_tool.cycle_frames(Codec())
    bus = ScriptedBus(clock, [(100.01, frames[-1])], stop)
    summary = echo_tool.run_echo_controller(bus, Codec(), stop, idle_s=0.5, poll_after_s=poll_after_s)
    assert summary["answered"] == 1 and len(bus.sent) == 1
    after = bus.timeouts[1:]  # the receives after the one that took the frame
    polls = math.ceil(poll_after_s / POLL_S)
    assert bus.timeouts[0] == 0.05 and after[:polls] == [0.0] * polls and set(after[polls:]) == {0.05}
    assert len(after) > polls + 5  # then it slept until idle


def test_the_lockstep_echo_plant_polls_for_spin_then_sleeps_for_the_answer(monkeypatch: pytest.MonkeyPatch) -> None:
    """The echo plant waits for each answer as the plant node does: polling for ``spin_s``
    after publishing, then one waiting receive."""
    clock, stop = HandClock(100.0), threading.Event()
    monkeypatch.setattr(echo_tool, "time", clock)
    frames, command = echo_tool.cycle_frames(Codec())
    command.data[7] = 0  # the first cycle's counter
    bus = ScriptedBus(clock, [(100.001, command)], stop)
    cfg = echo_tool.EchoConfig(rate_hz=1000.0, seconds=0.001, spin_s=300e-6, lockstep=True)
    result = echo_tool.run_echo_plant(bus, Codec(), cfg, stop)
    assert result["cycles"] == 1 and result["missing_commands"] == 0 and len(bus.sent) == len(frames)
    polls = math.ceil(300e-6 / POLL_S)  # 40: 39 polls take 297.6 us
    assert bus.timeouts[:polls] == [0.0] * polls and len(bus.timeouts) == polls + 1 and bus.timeouts[-1] > 0.99
