"""What a new user met first (crashes at the end of a stop, wrong braking distances, silent
replays, a controller at the wrong period, the fault verdicts on a busy host): each rule as
the user relies on it."""

from __future__ import annotations

import threading
from dataclasses import replace
from pathlib import Path

import can
import numpy as np
import pytest
from netns import ABS_HIL, in_netns, needs_netns
from test_bus import service_cfg
from test_faults import _clean_row
from test_logs import recorded

from abs_hil.analysis.plots import moving_mean, slip_limits
from abs_hil.cli import main
from abs_hil.cli.controller import format_text as controller_text
from abs_hil.cli.plant import missed_warning
from abs_hil.cli.replay import id_filter, schedule
from abs_hil.cli.simulate import format_text
from abs_hil.contract.codec import Codec
from abs_hil.core.kpi import compute_kpis
from abs_hil.nodes.logs import SequenceCheck, _loggable
from abs_hil.nodes.loop import RunConfig, simulate
from abs_hil.nodes.plant_node import PlantNodeConfig
from abs_hil.tools.faults import CaseEvidence, ControllerReport, PlantReport, clean_run_faults, timing_misses
from abs_hil.tools.faults.checks import plant_kill_handled
from abs_hil.tools.runner import run_in_process
from conftest import run, scenario
from plant_emulator.scenario import shipped_scenarios


@pytest.fixture(scope="module")
def tmpdir_module(tmp_path_factory: pytest.TempPathFactory) -> str:
    return str(tmp_path_factory.mktemp("reports"))


# --- 1: the text output of every controller, and of an external one ---------------------------
@pytest.mark.parametrize("controller", ["none", "rule-based", "smc", "smc-ndob"])
def test_text_output_names_gains_only_for_controllers_that_have_them(controller: str) -> None:
    summary = run("high_mu", controller).summary()
    text = format_text(summary)
    assert ("(K " in text) == (controller in ("smc", "smc-ndob"))
    assert (summary["gains"] is None) == (controller in ("none", "rule-based"))


def test_the_plant_and_the_kpi_text_of_a_stop_with_an_external_controller(
    tmpdir_module: str, capfd: pytest.CaptureFixture
) -> None:
    summary = run("high_mu", "smc-ndob").summary() | {"controller": "external", "gains": None}
    assert format_text(summary).startswith("scenario high_mu, controller external, actuator ideal")
    _, log = recorded(".blf", tmpdir_module)
    assert main(["kpi", str(log), "--scenario", "low_mu"]) == 0
    assert "braking distance" in capfd.readouterr().out


def test_the_controller_text_of_a_gainless_controller() -> None:
    summary = {
        "algo": "rule-based",
        "gains": None,
        "control_period_s": 0.005,
        "cycles": 10,
        "runs_started": 1,
        "state": "passive",
        "rejected_total": 0,
        "rejections": {},
        "incomplete_cycles": 0,
        "held_frames": 0,
        "foreign_sender_on_command_ids": 0,
        "passive_episodes": 0,
        "latency": {"count": 0},
        "supervisor": {"give_backs": 2, "given_back_wheel_s": 0.05, "base_braking_at_s": 1.5, "reason": "r"},
    }
    text = controller_text(summary)
    assert text.startswith("controller rule-based: 10 cycles of 5 ms")
    given = "braking given back 2x (0.050 wheel-s); base braking from 1.500 s: r"
    assert f"supervisor        {given} (the last run)" in text


# --- 4: replay ----------------------------------------------------------------------------
def test_a_replay_from_start_s_starts_its_clock_at_the_first_frame_it_sends() -> None:
    """Reading the frames before --start takes time: none of it may be spent from the
    schedule, or the first frames go out late, in a burst."""
    frames = [can.Message(timestamp=100.0 + 0.001 * k, arbitration_id=0x100) for k in range(10_000)]
    now = [0.0]

    def slow_reader():  # each frame read costs 1 ms of the clock
        for frame in frames:
            now[0] += 0.001
            yield frame

    plan = list(schedule(slow_reader(), 6.0, 7.0, 1.0, None, 0.0, clock=lambda: now[0]))
    first_frame, first_deadline = plan[0]
    assert first_frame.timestamp == pytest.approx(106.0)
    assert first_deadline == pytest.approx(6.001)  # when it was read, not 0
    gaps = np.diff([deadline for _, deadline in plan])
    assert np.allclose(gaps, 0.001) and len(plan) == 1001


def test_replay_only_plant_carries_run_control() -> None:
    codec = Codec()
    ids = id_filter(codec, "plant")
    assert codec.frame_id("RunControl") in ids and codec.frame_id("WheelSpeedsFront") in ids
    assert codec.frame_id("BrakeTorqueCommand") not in ids


def test_a_replay_that_cannot_keep_up_says_so_and_exits_1(tmpdir_module: str, capfd: pytest.CaptureFixture) -> None:
    _, log = recorded(".blf", tmpdir_module)  # 1 kHz of cycles: at 10000x, 50 000 frames a second and more
    assert main(["replay", str(log), "--interface", "virtual", "--channel", "fast", "--speed", "10000"]) == 1
    assert "fell behind" in capfd.readouterr().err


# --- 5: the logger ------------------------------------------------------------------------
def test_the_logger_writes_what_it_received_as_received(tmp_path: Path) -> None:
    path = tmp_path / "x.log"
    writer = can.Logger(str(path))
    writer.on_message_received(_loggable(can.Message(arbitration_id=0x100, data=b"\x00" * 8, is_rx=False)))
    writer.stop()
    assert path.read_text().rstrip().endswith(" R")


def test_repeated_counters_are_repeats_not_losses() -> None:
    codec = Codec()
    check = SequenceCheck(codec)
    frame = codec.encode("WheelSpeedsFront", {"WheelSpeed_FL": 1.0, "WheelSpeed_FR": 1.0})
    for _ in range(5):
        check.see(frame)
    assert sum(check.lost.values()) == 0 and check.repeated["WheelSpeedsFront"] == 4
    check.see(codec.encode("WheelSpeedsFront", {"WheelSpeed_FL": 1.0, "WheelSpeed_FR": 1.0}, counter=3))
    assert check.lost["WheelSpeedsFront"] == 2  # counter 0 then 3: two frames lost


# --- 6, 8: buses ---------------------------------------------------------------------------
@needs_netns
def test_udp_multicast_without_a_route_says_how_to_add_one() -> None:
    script = (
        f"ip route del 224.0.0.0/4 dev lo; exec {ABS_HIL} controller --interface udp_multicast --channel 239.74.163.2"
    )
    p = in_netns(script, timeout=120)
    assert p.returncode == 2 and len(p.stderr.strip().splitlines()) == 1, p.stderr
    assert "ip route add 224.0.0.0/4 dev lo" in p.stderr and "vcan" not in p.stderr


@needs_netns
def test_netns_gives_a_command_the_multicast_route(capfd: pytest.CaptureFixture) -> None:
    assert main(["netns", "--", "sh", "-c", "ip route show table all | grep -q 224.0.0.0/4"]) == 0
    assert main(["netns", "--", "sh", "-c", "exit 3"]) == 3


# --- 7: the controller runs at the plant's cycle -------------------------------------------
def test_a_controller_set_for_1_ms_runs_a_200_hz_plant_at_5_ms_exactly_as_offline() -> None:
    cfg = service_cfg("high_mu")
    assert cfg.controller.control_period_s == 0.001
    outcome = run_in_process(scenario("high_mu"), cfg, PlantNodeConfig(rate_hz=200.0), threading.Event())
    assert outcome.ok
    node = outcome.summary["controller_node"]
    assert node["control_period_s"] == 0.005 and node["watchdog_s"] >= 3 * 0.005
    offline = simulate(scenario("high_mu"), RunConfig(control_period_s=0.005, quantise=True)).summary()
    for key in ("bd_m", "ise", "iaca_nm", "stop_time_s"):
        assert outcome.summary[key] == offline[key], key


# --- 11: braking distance over ground, never below the bound --------------------------------
SHIPPED = shipped_scenarios()


@pytest.mark.parametrize("name", SHIPPED)
@pytest.mark.parametrize("controller", ["none", "smc-ndob"])
def test_no_stop_of_a_shipped_scenario_beats_the_physical_bound(name: str, controller: str) -> None:
    s = run(name, controller).summary()
    assert s["reached_exit"], "the car must come to the exit speed within the scenario's time"
    assert s["bd_ratio"] >= 1.0 and not s["below_bound"]


def test_a_car_that_still_slides_sideways_has_not_stopped() -> None:
    """Forward speed at the exit speed while the car slides sideways: the stop goes on, and
    the distance is the path over ground."""
    t = np.linspace(0.0, 2.0, 201)
    vx = np.maximum(10.0 - 10.0 * t, 0.0)  # forward motion gone at t = 1 s
    vy = np.where(t < 1.5, 3.0, 0.0)  # still sliding sideways until t = 1.5 s
    speed = np.hypot(vx, vy)
    zeros = np.zeros((t.size, 4))
    k = compute_kpis(t, speed, zeros, zeros, zeros, v_exit=1.0)
    assert k.stop_time_s == pytest.approx(1.5, abs=0.011)
    assert k.bd_m > compute_kpis(t, vx, zeros, zeros, zeros, v_exit=1.0).bd_m + 1.0


def test_split_mu_without_select_low_spins_and_still_stops_within_its_time() -> None:
    s = run("split_mu", "none").summary()
    assert s["heading_deviation_deg"] > 45.0  # it does spin
    assert s["reached_exit"] and s["bd_ratio"] > 1.0


# --- 10: the figure ---------------------------------------------------------------------------
def test_the_slip_axis_fits_the_slips_and_the_torque_is_smoothed() -> None:
    s = run("high_mu", "smc-ndob").series
    low, high = slip_limits(s["slip"], s["slip_ref"])
    assert -0.3 < low < float(np.min(s["slip_ref"])) and high > 0.0
    locked = run("high_mu", "none").series
    assert slip_limits(locked["slip"], locked["slip_ref"])[0] == -1.05
    t = np.arange(0.0, 1.0, 0.001)
    chatter = np.where(np.arange(t.size) % 2 == 0, 0.0, 2000.0)[:, None] * np.ones(4)
    assert np.allclose(moving_mean(t, chatter)[50:-50], 1000.0, rtol=0.06)


# --- 12, 13: rate-dependent defaults, a loop that cannot keep up ------------------------------
def test_the_command_timeout_default_follows_the_rate() -> None:
    assert PlantNodeConfig(rate_hz=1000.0).command_timeout == 0.01
    assert PlantNodeConfig(rate_hz=200.0).command_timeout == 0.01
    assert PlantNodeConfig(rate_hz=50.0).command_timeout == 0.04
    assert PlantNodeConfig(rate_hz=50.0, command_timeout_s=0.1).command_timeout == 0.1


def test_a_realtime_loop_that_missed_many_cycles_says_so_and_suggests_a_rate() -> None:
    plant = {"mode": "realtime", "rate_hz": 1000.0, "steps": 1000, "missing_commands": 210, "host_steal_pct": 17.5}
    warning = missed_warning(plant)
    assert "21.0 %" in warning and "17.5 %" in warning and "--rate 500" in warning
    assert missed_warning(plant | {"missing_commands": 10}) is None
    assert missed_warning(plant | {"mode": "lockstep"}) is None


# --- 14: verdicts from the evidence, not the host's speed -----------------------------------
def test_a_clean_run_that_fell_back_while_the_bus_saw_the_plant_silent_is_no_fault() -> None:
    """The recording showed the plant silent 11.66 ms: evidence of a stall, though the nodes'
    own records stayed within a cycle (4.1 ms here; the report's 6.1 ms is itself a cycle
    late at 200 Hz, and a command that late is too old to apply)."""
    row = _clean_row(lost_at=1.83, stall_ms=4.1, silence_ms=11.66)
    assert clean_run_faults(row) == []
    late = _clean_row(stall_ms=6.1).controller  # the report's controller: a cycle late
    assert clean_run_faults(replace(row, sensor_silence_max_ms=6.0, controller=late)) == []
    (fault,) = clean_run_faults(replace(row, sensor_silence_max_ms=6.0))  # no evidence of a stall: the product's
    assert "1.83 s" in fault and "6 ms" in fault


def test_a_late_watchdog_is_a_timing_figure_when_the_host_made_it_late() -> None:
    def row(raw_us: float, own_us: float) -> CaseEvidence:
        ctrl = ControllerReport(
            watchdog_s=0.015, passive_episodes=1, detection_max_us=raw_us, detection_own_max_us=own_us
        )
        return CaseEvidence(
            rate_hz=200.0, timeout_cycles=3, plant=PlantReport(rate_hz=200.0), controller=ctrl, kill="plant"
        )

    (miss,) = timing_misses(row(900_000.0, 16_000.0))
    assert "900.0 ms" in miss
    assert timing_misses(row(16_000.0, 16_000.0)) == []
    assert not any("did not go passive" in v for v in plant_kill_handled(row(900_000.0, 16_000.0)))
    assert any("did not go passive" in v for v in plant_kill_handled(row(900_000.0, 900_000.0)))
