"""The fault campaign behind ``abs-hil faults``.

Each case is one realtime stop with the plant, the controller and (where the case needs
them) the fault-injecting gateway or a third node as separate OS processes, started as a
user would start them, and a logger recording the plant's bus. The row of the fault matrix
is read from what the nodes themselves report: what detected the fault and how fast, how
each node reacted and recovered, BD/BD_min, the frames rejected, and the frames the logger
lost. Each case also states what must hold (``holds``/``violations``).

Topology: the plant, the logger and any third node are on bus A. In the gateway cases the
controller is on bus B behind ``abs-hil inject``; otherwise it is on A as well.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from abs_hil.contract.codec import COMMAND_MESSAGES, RUN_COMMANDS, SENSOR_MESSAGES, STALE_DELTA, Codec
from abs_hil.nodes.bus import BusSpec
from abs_hil.nodes.controller_node import ServiceConfig
from abs_hil.nodes.logs import ReadStatus, read_frames
from abs_hil.nodes.loop import RunConfig, controller_config, default_gains
from abs_hil.nodes.plant_node import PlantNodeConfig
from abs_hil.nodes.realtime import default_spin_us, host_cpu_ticks, host_steal_pct
from abs_hil.tools.runner import Recording, controller_args, plant_args
from plant_emulator.bounds import locked_wheel_distance
from plant_emulator.scenario import load_scenario


@dataclass(frozen=True)
class FaultCase:
    """One line of the campaign: what is done to the loop."""

    name: str
    fault: str
    gateway: tuple[str, ...] = ()  # abs-hil inject flags, applied in both directions
    third_node: tuple[str, str, float] | None = None  # (kind, messages, frames per second)
    kill: str | None = None  # "plant" or "controller", SIGKILLed mid-stop, then started again


SENSOR_IDS = "WheelSpeedsFront,WheelSpeedsRear,VehicleReference,WheelLoads"
CASES = (
    FaultCase("baseline", "no fault"),
    FaultCase("drop_1pct", "1 % of frames dropped at random", ("--drop", "0.01")),
    FaultCase("drop_10pct", "10 % of frames dropped at random", ("--drop", "0.10")),
    FaultCase("burst_50ms", "every frame dropped for 50 ms", ("--burst", "50", "--burst-at", "1.2")),
    FaultCase("delay_1ms", "every frame delayed 1 ms each way", ("--delay", "1")),
    FaultCase("delay_2ms", "every frame delayed 2 ms each way", ("--delay", "2")),
    FaultCase("delay_5ms", "every frame delayed 5 ms each way", ("--delay", "5")),
    FaultCase("jitter_0_5ms", "each frame delayed 0-5 ms (uniform, order kept)", ("--jitter", "5")),
    FaultCase("duplicate_5pct", "5 % of frames sent twice", ("--duplicate", "0.05")),
    FaultCase("reorder_5pct", "5 % of frames swapped with the next", ("--reorder", "0.05")),
    FaultCase("corrupt_2pct", "one bit flipped in 2 % of frames", ("--corrupt", "0.02")),
    FaultCase(
        "spoof_commands",
        "third node: zero-torque brake commands with a bad E2E CRC, 1000/s",
        (),
        ("bad-crc", "BrakeTorqueCommand", 1000.0),
    ),
    FaultCase(
        "stale_replay",
        "third node: wheel speeds and commands replayed 20 ms late (valid CRC, stale counter)",
        (),
        ("replay", "WheelSpeedsFront,BrakeTorqueCommand", 0.0),
    ),
    FaultCase(
        "wrong_dlc",
        "third node: wheel speeds and commands cut to 6 bytes, 500/s",
        (),
        ("wrong-dlc", "WheelSpeedsFront,BrakeTorqueCommand", 500.0),
    ),
    FaultCase(
        "out_of_range",
        "third node: valid E2E, wheel speed 256 rad/s and torque 4095 N m, 500/s",
        (),
        ("out-of-range", "WheelSpeedsFront,BrakeTorqueCommand", 500.0),
    ),
    FaultCase("flood_foreign", "third node: 5000 frames/s of other IDs", (), ("foreign", "", 5000.0)),
    FaultCase(
        "flood_bad_crc",
        "third node: 5000 frames/s of our IDs with bad CRCs",
        (),
        ("bad-crc", SENSOR_IDS + ",BrakeTorqueCommand", 5000.0),
    ),
    FaultCase("plant_killed", "plant SIGKILLed mid-stop, a new plant started 0.5 s later", kill="plant"),
    FaultCase("controller_killed", "controller SIGKILLed mid-stop, a new one started 0.5 s later", kill="controller"),
)
CASE_NAMES = tuple(case.name for case in CASES)


@dataclass(frozen=True)
class CampaignConfig:
    """How the campaign runs. The default 200 Hz leaves room for the Python gateway's
    hop (about 0.2 ms each way, p99 about 2 ms); a hardware gateway allows 1 kHz."""

    bus_a: BusSpec
    bus_b: BusSpec | None
    out_dir: Path
    scenario: str = "high_mu"
    algo: str = "smc-ndob"
    rate_hz: float = 200.0
    watchdog_cycles: int = 3
    timeout_cycles: int = 3  # the plant's command timeout, in cycles
    max_command_age: int | None = 0  # the plant discards commands older than this (cycles)
    kill_after_s: float = 1.0
    restart_after_s: float = 0.5
    seed: int = 0
    dbc: str | None = None
    cases: tuple[str, ...] = CASE_NAMES


@dataclass
class _Node:
    name: str
    proc: subprocess.Popen
    out: Path
    err: Path

    def summary(self) -> dict | None:
        try:
            return json.loads(self.out.read_text())
        except (OSError, ValueError):
            return None

    def last_error(self) -> str:
        lines = [x for x in self.err.read_text(errors="replace").splitlines() if x.strip()] if self.err.exists() else []
        return lines[-1] if lines else f"exit {self.proc.returncode}"


@dataclass
class _Case:
    """The processes of one running case and the files they write."""

    cfg: CampaignConfig
    case: FaultCase
    dir: Path
    nodes: list[_Node] = field(default_factory=list)

    def start(self, name: str, args: list[str], ready: str | None = None, nice: int = 0) -> _Node:
        out, err = self.dir / f"{name}.json", self.dir / f"{name}.err"
        env = {**os.environ, "PYTHONUNBUFFERED": "1"}
        with out.open("w") as fo, err.open("w") as fe:
            proc = subprocess.Popen(
                [sys.executable, "-m", "abs_hil", *args], stdout=fo, stderr=fe, env=env, start_new_session=True
            )
        if nice:
            os.setpriority(os.PRIO_PROCESS, proc.pid, nice)
        node = _Node(name, proc, out, err)
        self.nodes.append(node)
        if ready is not None:
            self.wait_for(node, ready)
        return node

    def wait_for(self, node: _Node, text: str, timeout_s: float = 120.0) -> None:
        """Wait for a node's ready line (its start, with imports and the compiled physics
        loaded, took up to 25 s in vcan-vm on a loaded host)."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if text in node.err.read_text(errors="replace"):
                return
            if node.proc.poll() is not None:
                raise CampaignError(f"{self.case.name}: {node.name} exited early: {node.last_error()}")
            time.sleep(0.02)
        raise CampaignError(f"{self.case.name}: {node.name} did not start within {timeout_s:g} s")

    def stop(self, node: _Node, timeout_s: float = 15.0) -> None:
        if node.proc.poll() is None:
            node.proc.send_signal(signal.SIGINT)
        try:
            node.proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            node.proc.kill()
            node.proc.wait()

    def kill_all(self) -> None:
        for node in self.nodes:
            if node.proc.poll() is None:
                node.proc.kill()
                node.proc.wait()


class CampaignError(Exception):
    """A case could not be run at all (a node failed to start); the message is one line."""


def campaign_service(cfg: CampaignConfig) -> ServiceConfig:
    """The controller as the campaign runs it: the scenario's gains and nominal vehicle, at the
    plant's cycle, polling where a frame is due (the command line's default)."""
    scenario = load_scenario(cfg.scenario)
    run = RunConfig(controller=cfg.algo, control_period_s=1.0 / cfg.rate_hz)
    return ServiceConfig(
        algo=cfg.algo,
        controller=controller_config(scenario, run, default_gains(scenario, cfg.algo)),
        watchdog_cycles=cfg.watchdog_cycles,
        output=run.resolved_output,
        spin_us=default_spin_us(),
        dbc=cfg.dbc,
    )


def campaign_plant(cfg: CampaignConfig) -> PlantNodeConfig:
    """The plant as the campaign runs it: realtime at the campaign's rate and timeouts."""
    return PlantNodeConfig(
        mode="realtime",
        rate_hz=cfg.rate_hz,
        command_timeout_s=cfg.timeout_cycles / cfg.rate_hz,
        max_command_age=cfg.max_command_age,
        spin_us=default_spin_us(),
        dbc=cfg.dbc,
    )


def _controller_args(cfg: CampaignConfig, spec: BusSpec) -> list[str]:
    return ["controller", *controller_args(spec, cfg.scenario, campaign_service(cfg))]


def _plant_args(cfg: CampaignConfig) -> list[str]:
    return ["plant", *plant_args(cfg.bus_a, cfg.scenario, campaign_plant(cfg))]


def run_case(cfg: CampaignConfig, case: FaultCase) -> dict:
    """Run one case and return its row of the fault matrix."""
    if case.gateway and cfg.bus_b is None:
        raise CampaignError(f"{case.name}: the gateway cases need a second bus (--b)")
    case_dir = cfg.out_dir / case.name
    case_dir.mkdir(parents=True, exist_ok=True)
    run = _Case(cfg, case, case_dir)
    recording = Recording(cfg.bus_a, str(case_dir / "bus.blf"), cfg.dbc)
    try:
        outcome = _drive(run, recording)
    finally:
        run.kill_all()
        log = recording.finish()
    outcome |= bus_witness(case_dir / "bus.blf", cfg.dbc)
    return matrix_row(cfg, case, outcome, log or {})


def bus_witness(path: Path, dbc: str | None) -> dict:
    """What the bus log saw, as a witness beside the nodes' own accounts: ControllerStatus
    frames with the warning lamp on, and the plant's longest silence within a run [ms]
    (RunControl start to a sensor message's first frame, then between its frames, or to the
    next start if the run never stopped; by the kernel's receive stamps)."""
    codec, status = Codec(dbc), ReadStatus()
    status_id, run_id = codec.frame_id("ControllerStatus"), codec.frame_id("RunControl")
    cycle_ids = {codec.frame_id(name) for name in SENSOR_MESSAGES}
    lamp, gap_max, last = 0, 0.0, {}
    start, stop = RUN_COMMANDS["start"], RUN_COMMANDS["stop"]
    for frame in read_frames(path, status):
        frame_id = frame.arbitration_id
        if frame_id in cycle_ids:
            if frame_id in last:
                gap_max = max(gap_max, frame.timestamp - last[frame_id])
                last[frame_id] = frame.timestamp
        elif frame_id == status_id and (d := codec.decode(frame)) is not None:
            lamp += int(d.signals["WarningLamp"])
        elif frame_id == run_id and (d := codec.decode(frame)) is not None:
            command = int(d.signals["Command"])
            if command == start:
                if last:  # a run with no stop: its plant went silent (killed) until this one began
                    gap_max = max(gap_max, frame.timestamp - min(last.values()))
                last = dict.fromkeys(cycle_ids, frame.timestamp)
            elif command == stop:
                last = {}
    return {"warning_lamp_frames": lamp, "sensor_silence_max_ms": round(gap_max * 1000.0, 2)}


def _drive(run: _Case, recording: Recording) -> dict:
    cfg, case = run.cfg, run.case
    gateway = None
    controller_bus = cfg.bus_a
    if case.gateway:
        sides = [*cfg.bus_a.to_args("a"), *cfg.bus_b.to_args("b")]
        flags = [*case.gateway, "--seed", str(cfg.seed), "--format", "json"]
        gateway = run.start("gateway", ["inject", *sides, *flags], ready="injecting")
        controller_bus = cfg.bus_b
    controller = run.start("controller", _controller_args(cfg, controller_bus), ready="serving")
    plant = run.start("plant", _plant_args(cfg), ready="abs-hil plant:")
    cpu_at_start = host_cpu_ticks()
    third = None
    killed_at = None
    if case.third_node is not None:
        kind, messages, rate = case.third_node
        time.sleep(0.5)  # inside the stop, so that both nodes hear every frame it sends
        args = ["inject", *cfg.bus_a.to_args("on"), "--send", kind, "--duration", "2.0", "--format", "json"]
        args += (["--messages", messages] if messages else []) + (["--rate", repr(rate)] if rate else [])
        third = run.start("third_node", [*args, "--seed", str(cfg.seed)], ready="abs-hil inject:", nice=THIRD_NODE_NICE)
    second = None
    if case.kill is not None:
        time.sleep(cfg.kill_after_s)
        victim = plant if case.kill == "plant" else controller
        killed_at = time.monotonic()  # the machine's clock, which the plant stamps its fallbacks with
        victim.proc.send_signal(signal.SIGKILL)
        victim.proc.wait()
        time.sleep(cfg.restart_after_s)
        if case.kill == "plant":
            plant = second = run.start("plant_2", _plant_args(cfg), ready="abs-hil plant:")
        else:
            controller = second = run.start("controller_2", _controller_args(cfg, controller_bus), ready="serving")
    try:
        plant.proc.wait(timeout=120.0)
    except subprocess.TimeoutExpired:
        raise CampaignError(f"{case.name}: the plant did not finish within 120 s") from None
    steal = host_steal_pct(cpu_at_start, host_cpu_ticks())
    if third is not None:
        third.proc.wait(timeout=10.0)
    time.sleep(0.2)
    for node in (controller, gateway):
        if node is not None:
            run.stop(node)
    failures = [
        f"{n.name} failed: {n.last_error()}"
        for n in run.nodes
        if n.proc.returncode not in (0, -signal.SIGKILL) or (n.proc.returncode == 0 and n.summary() is None)
    ]
    return {
        "plant": plant.summary(),
        "controller": controller.summary(),
        "sent_on_a": _sent_on_a(run, controller_bus == cfg.bus_a),
        "gateway": gateway.summary() if gateway else None,
        "third_node": third.summary() if third else None,
        "host_steal_pct": steal,
        "restarted": second is not None,
        "killed_at": killed_at,
        "failures": failures,
    }


def _sent_on_a(run: _Case, controller_on_a: bool) -> int | None:
    """Frames all senders put on bus A, from their own counts; None if a sender was killed
    (its count died with it)."""
    total = 0
    for node in run.nodes:
        summary = node.summary()
        if summary is None:
            return None
        if node.name.startswith("plant"):
            total += summary["plant"]["frames_sent"]
        elif node.name.startswith("controller") and controller_on_a:
            total += summary["frames_sent"]
        elif node.name == "gateway":
            total += summary["b_to_a"]["sent"]
        elif node.name == "third_node":
            total += summary["sent_total"]
    return total


# --- reading the outcome ------------------------------------------------------------------


def _sum_sent(third: dict | None, names: tuple[str, ...] | set[str]) -> int:
    return sum(n for name, n in (third or {}).get("sent", {}).items() if name in names)


def matrix_row(cfg: CampaignConfig, case: FaultCase, outcome: dict, log: dict) -> dict:
    """One row of the fault matrix from the nodes' own summaries."""
    scenario = load_scenario(cfg.scenario)
    run_summary = outcome["plant"] or {}
    plant = run_summary.get("plant") or {}
    ctrl = outcome["controller"] or {}
    period_ms = 1000.0 / cfg.rate_hz
    killed = kill_episode(plant, outcome["killed_at"]) if case.kill == "controller" else None
    detections: list[str] = []
    timed: list[float] = []
    reaction: list[str] = []
    recovery: list[str] = []
    c_rej = ctrl.get("rejections", {})
    p_rej = plant.get("rejections", {})
    for who, rej in (("controller", c_rej), ("plant", p_rej)):
        causes = ", ".join(f"{k} {v}" for k, v in rej.items() if v)
        if causes:
            detections.append(f"{who} E2E/DBC check on receipt: {causes}")
    if ctrl.get("frames_lost_by_counter"):
        detections.append(f"controller alive counter: {ctrl['frames_lost_by_counter']} frames lost")
    if ctrl.get("foreign_sender_on_command_ids"):
        detections.append(f"controller: {ctrl['foreign_sender_on_command_ids']} frames of a foreign sender on its IDs")
    wd = ctrl.get("watchdog_detection", {})
    episodes = ctrl.get("passive_episodes", 0)  # sensor timeouts within a run
    if episodes > 0:
        timed.append(wd["max_us"] / 1000.0)
        detections.append(
            f"controller watchdog ({episodes}x) after at most {wd['max_us'] / 1000.0:.1f} ms "
            f"(set to {ctrl['watchdog_s'] * 1000:.0f} ms of silence)"
        )
        reaction.append(f"controller passive {episodes}x (no commands, warning lamp on)")
        recovery.append("controller active again on the next complete sensor cycle")
    if plant.get("abs_lost_at_s") is not None:
        ms = plant["fallback_detection_s"] * 1000.0
        timed.append(ms)
        detections.append(
            f"plant command timeout after {ms:.1f} ms (at {cfg.timeout_cycles * period_ms:.0f} ms, checked per step)"
        )
        reaction.append(
            f"plant base braking {plant['fallback_episodes']}x, {plant['base_braking_cycles']} cycles; "
            f"ABS lost at t = {plant['abs_lost_at_s']:.3f} s"
        )
        if plant.get("abs_regained_at_s") is not None:
            recovery.append(f"ABS regained at t = {plant['abs_regained_at_s']:.3f} s")
    if killed is not None:
        ms = killed["after_s"] * 1e3
        reaction.append(f"the kill: ABS lost at t = {killed['lost_at_s']:.3f} s, after {ms:.1f} ms")
        if killed["regained_at_s"] is not None:
            recovery.append(f"ABS back with the new controller at t = {killed['regained_at_s']:.3f} s")
    if plant.get("stale_commands"):
        detections.append(f"plant: {plant['stale_commands']} commands too old to apply")
    if ctrl.get("held_frames"):
        reaction.append(f"controller held {ctrl['held_frames']} missing frames one cycle")
    if ctrl.get("incomplete_cycles"):
        reaction.append(f"{ctrl['incomplete_cycles']} incomplete cycles skipped")
    missing = plant.get("missing_commands", 0)
    if missing:
        reaction.append(f"plant held the last command in {missing} cycles")
    if sum(c_rej.values()) + sum(p_rej.values()):
        reaction.append("rejected frames never applied")
    if case.kill == "plant" and outcome["restarted"]:
        recovery.append(f"controller served the new plant ({ctrl.get('runs_started', 0)} runs)")
    rejected = ctrl.get("rejected_total", 0) + plant.get("rejected_total", 0)
    if outcome["sent_on_a"] is not None:  # every sender's own count against the log's
        lost = outcome["sent_on_a"] - log.get("frames", 0)
        lost_by = "frame counts"
    else:  # a sender was killed: the alive-counter gaps of the plant's messages
        plant_ids = _plant_sent_messages(cfg)
        lost = sum(v for k, v in log.get("lost_by_counter", {}).items() if k in plant_ids)
        lost_by = "alive counters"
    latency = ctrl.get("latency", {})
    lost_at, regained_at = plant.get("abs_lost_at_s"), plant.get("abs_regained_at_s")
    if killed is not None:  # the kill's loss and recovery, not an earlier stall's
        lost_at, regained_at = killed["lost_at_s"], killed["regained_at_s"]
    row = {
        "fault": case.name,
        "description": case.fault,
        "detected": bool(detections),
        "detection": "; ".join(detections) or "not detected",
        "detection_ms": _detection_ms(case, timed, ctrl, plant, killed),
        "reaction": "; ".join(reaction) or "none needed",
        "recovery": "; ".join(recovery) or "-",
        "bd_ratio": run_summary.get("bd_ratio"),
        "bd_ratio_base_braking": round(locked_wheel_distance(scenario) / run_summary["bd_min_m"], 5)
        if run_summary
        else None,
        "wheel_lock": run_summary.get("wheel_lock"),
        "frames_rejected": rejected,
        "logger_frames_lost": lost,
        "logger_frames": log.get("frames", 0),
        "logger_lost_by": lost_by,
        "warning_lamp_frames": outcome["warning_lamp_frames"],
        "sensor_silence_max_ms": outcome["sensor_silence_max_ms"],
        "host_steal_pct": outcome["host_steal_pct"],
        "controller_latency_us": {k: latency.get(k) for k in ("p50_us", "p99_us", "max_us", "count")},
        "missed_commands_pct": round(100.0 * missing / (plant.get("steps", 0) + 1), 2),  # steps + 1 cycles
        "rejections": {
            "controller": {k: v for k, v in c_rej.items() if v},
            "plant": {k: v for k, v in p_rej.items() if v},
        },
        "abs_lost_at_s": lost_at,
        "abs_regained_at_s": regained_at,
        "kill_episode": killed,
        "failures": outcome["failures"],
        "nodes": {k: outcome[k] for k in ("controller", "gateway", "third_node")} | {"plant": plant},
    }
    violations = _violations(cfg, case, row, outcome, log)
    row["holds"] = not violations
    row["violations"] = violations
    row["timing_misses"] = timing_misses(cfg, case, row)
    return row


#: The third node's niceness. On a bench it is another ECU with a CPU of its own; here it
#: shares the nodes' cores (at 5000 frames/s about a fifth of one), and its CPU time must not
#: count as the controller's latency. Its rate is measured (``frames_per_s``), not assumed.
THIRD_NODE_NICE = 19

#: A third node sending this many frames per second or more floods the bus.
FLOOD_HZ = 5000.0

#: How late the third node replays what it heard (intruder.py's default).
REPLAY_DELAY_MS = 20.0


def replay_premise_broken(row: dict) -> str | None:
    """Why the replay case cannot be judged, if it cannot: its premise is that every genuine
    frame reaches a node before its replay, 20 ms later. A node that stalled longer than
    that (its own latency or lateness says so) breaks it; E2E profile 2 then cannot tell a
    replay from a late genuine frame (only a freshness value, as SecOC's, could)."""
    plant, ctrl = row["nodes"]["plant"], row["nodes"].get("controller") or {}
    stall_ms = (
        max((plant.get("lateness") or {}).get("max_us") or 0.0, (ctrl.get("latency") or {}).get("max_us") or 0.0)
        / 1000.0
    )
    if stall_ms > REPLAY_DELAY_MS:
        return f"a node stalled {stall_ms:.1f} ms, longer than the {REPLAY_DELAY_MS:g} ms replay delay"
    # the third node itself may stall: a replay STALE_DELTA or more counter values old reads as
    # ahead of the genuine stream (skipped, or even accepted), not as stale; one older than
    # STALE_DELTA - 1 cycles in time may be
    age_ms = (row["nodes"].get("third_node") or {}).get("replay_age_max_ms") or 0.0
    limit_ms = (STALE_DELTA - 1) * 1000.0 / plant.get("rate_hz", 200.0)
    if age_ms > limit_ms:
        return f"the third node replayed a frame {age_ms:.1f} ms old, more than {STALE_DELTA - 1} cycles"
    return None


def clean_run_faults(row: dict) -> list[str]:
    """What makes a clean run's row a fault. It rejects no frame. Its warning lamp may light
    only when the bus saw the plant silent for longer than the controller's watchdog, and
    the plant may fall back only when a node stalled for more than two cycles: a loaded host
    can deschedule a node that long, and then detecting it is the watchdogs' job. A wheel
    may lock only in a stop that fell back: base braking is the driver's torque, which locks
    the wheels by design. The end of a stop is no fault."""
    out = []
    if row["frames_rejected"]:
        out.append(f"a clean run rejected {row['frames_rejected']} frames")
    plant, ctrl = row["nodes"]["plant"], row["nodes"].get("controller") or {}
    watchdog_ms = ctrl.get("watchdog_s", 0.0) * 1000.0
    if row["warning_lamp_frames"] and row["sensor_silence_max_ms"] <= watchdog_ms:
        out.append(
            f"the warning lamp lit in {row['warning_lamp_frames']} status frames of a clean run, yet the bus saw "
            f"the plant silent at most {row['sensor_silence_max_ms']} ms (watchdog {watchdog_ms:.0f} ms)"
        )
    two_cycles_ms = 2000.0 / plant["rate_hz"]
    stall_ms = (
        max((plant.get("lateness") or {}).get("max_us") or 0.0, row["controller_latency_us"]["max_us"] or 0.0) / 1000.0
    )
    timeout_ms = (plant.get("command_timeout_s") or 2.0 / plant["rate_hz"]) * 1000.0
    silence_ms = row["sensor_silence_max_ms"]
    if plant.get("abs_lost_at_s") is not None and stall_ms <= two_cycles_ms and silence_ms < timeout_ms:
        out.append(
            f"a clean run fell back to base braking at t = {plant['abs_lost_at_s']} s, yet no node stalled "
            f"longer than {stall_ms:.1f} ms (two cycles: {two_cycles_ms:g} ms) and the bus saw the plant silent "
            f"at most {silence_ms:g} ms (command timeout {timeout_ms:g} ms)"
        )
    if row["wheel_lock"] and plant.get("abs_lost_at_s") is None:
        out.append("a wheel locked in a clean run with ABS in control throughout")
    return out


def kill_episode(plant: dict, killed_at: float | None) -> dict | None:
    """The plant's fallback episode that a controller kill at ``killed_at`` (monotonic s)
    caused: the one in effect then or the first after it. Not the first loss, which on a
    slow machine may be a start-up stall; not found by simulated time, which lags the wall
    clock after the plant's schedule slipped."""
    if killed_at is None:
        return None
    for episode in plant.get("fallbacks") or []:
        regained = episode.get("regained_monotonic_s")
        if regained is None or regained > killed_at:
            return {
                **episode,
                "detected_after_kill_ms": round((episode["lost_monotonic_s"] - killed_at) * 1000.0, 2),
                "regained_after_kill_s": round(regained - killed_at, 3) if regained is not None else None,
            }
    return None


def _detection_ms(case: FaultCase, timed: list[float], ctrl: dict, plant: dict, killed: dict | None) -> float | None:
    """How long the fault took to detect: for a killed node, the time of the node that must
    detect it (a restarted controller's own start-up is another matter); else the slowest."""
    if case.kill == "controller":
        return round(killed["after_s"] * 1000.0, 2) if killed is not None else None
    if case.kill == "plant" and ctrl.get("passive_episodes"):
        return round(ctrl["watchdog_detection"]["max_us"] / 1000.0, 2)
    return round(max(timed), 2) if timed else None


def _plant_sent_messages(cfg: CampaignConfig) -> set[str]:
    db = Codec(cfg.dbc).db
    return {m.name for m in db.messages if "PlantEmulator" in m.senders}


def is_flood(case: FaultCase) -> bool:
    """Whether a third node floods the bus (``FLOOD_HZ`` or more)."""
    return case.third_node is not None and case.third_node[2] >= FLOOD_HZ


def watchdog_limit_ms(cfg: CampaignConfig, ctrl: dict) -> float:
    """How soon the controller must go passive once the plant is silent: its watchdog, one
    cycle for the last frame to be due, and 5 ms for the wake-up."""
    return ctrl.get("watchdog_s", 0) * 1000.0 + 1000.0 / cfg.rate_hz + 5.0


def timing_misses(cfg: CampaignConfig, case: FaultCase, row: dict) -> list[str]:
    """The claims under a third node that depend on the CPU the host gives the nodes, where
    missed: the controller answers within a cycle (latency p99), and under a flood the stop
    is as good as a clean one (BD/BD_min <= 1.02). They are figures measured per run, not
    functions of the code alone: on a shared two-core host whose hypervisor takes a fifth
    of its CPU or more (``host_steal_pct``), a flood that the nodes and the logger must each
    read in Python misses them (see README). The campaign reports them and exits 1 on them;
    the tests assert what holds on any host."""
    out = []
    if case.kill == "plant":
        ctrl = row["nodes"].get("controller") or {}
        raw_ms = ((ctrl.get("watchdog_detection") or {}).get("max_us") or 0.0) / 1000.0
        if raw_ms > (limit_ms := watchdog_limit_ms(cfg, ctrl)):
            out.append(
                f"the controller went passive {raw_ms:.1f} ms after the plant's last frame (> {limit_ms:.0f} ms)"
            )
    if case.third_node is None:
        return out
    cycle_ms = 1000.0 / cfg.rate_hz
    p99_ms = (row["controller_latency_us"]["p99_us"] or 0.0) / 1000.0
    if p99_ms >= cycle_ms:
        out.append(f"under a third node the controller's latency p99 {p99_ms:.2f} ms >= one cycle ({cycle_ms:g} ms)")
    if is_flood(case) and row["bd_ratio"] > 1.02:
        out.append(f"under the flood BD/BD_min {row['bd_ratio']} > 1.02")
    return out


def _violations(cfg: CampaignConfig, case: FaultCase, row: dict, outcome: dict, log: dict) -> list[str]:
    """What must hold for this case, and is not."""
    out = list(outcome["failures"])
    plant = row["nodes"]["plant"]
    ctrl = outcome["controller"] or {}
    if outcome["plant"] is None:
        return [*out, "the plant printed no summary"]
    if outcome["controller"] is None:
        out.append("the controller printed no summary")
    if row["logger_frames_lost"]:
        out.append(f"the logger lost {row['logger_frames_lost']} frames")
    if log.get("write_errors") or log.get("error"):
        out.append(f"the logger failed: {log.get('error') or log.get('write_errors')}")
    bd, base = row["bd_ratio"], row["bd_ratio_base_braking"]
    if bd > base:
        out.append(f"BD/BD_min {bd} is worse than base braking ({base})")
    third = outcome["third_node"]
    c_rej, p_rej = ctrl.get("rejections", {}), plant.get("rejections", {})
    if case.name == "baseline":
        out += clean_run_faults(row)
        if bd > 1.02:
            out.append(f"clean BD/BD_min {bd} > 1.02")
    if case.name == "corrupt_2pct":
        gw = outcome["gateway"] or {}
        if c_rej.get("bad_crc", 0) != gw.get("a_to_b", {}).get("corrupted", -1):
            out.append("the controller's bad-CRC count differs from the frames corrupted towards it")
        if p_rej.get("bad_crc", 0) > gw.get("b_to_a", {}).get("corrupted", 0):
            out.append("the plant counted more bad CRCs than were corrupted towards it")
    if third is not None:
        kind = third["kind"]
        sensor_sent = _sum_sent(third, set(SENSOR_IDS.split(",")))
        command_sent = _sum_sent(third, set(COMMAND_MESSAGES))
        cause = {"bad-crc": "bad_crc", "wrong-dlc": "wrong_dlc", "out-of-range": "out_of_range"}.get(kind)
        if cause is not None:
            if c_rej.get(cause, 0) != sensor_sent:
                out.append(f"controller {cause} {c_rej.get(cause, 0)} != {sensor_sent} bad sensor frames sent")
            if p_rej.get(cause, 0) != command_sent:
                out.append(f"plant {cause} {p_rej.get(cause, 0)} != {command_sent} bad command frames sent")
        if kind == "replay" and not replay_premise_broken(row):
            if c_rej.get("stale_counter", 0) + c_rej.get("repeated_counter", 0) < sensor_sent:
                out.append("a replayed sensor frame was not rejected")
            if p_rej.get("stale_counter", 0) + p_rej.get("repeated_counter", 0) < command_sent:
                out.append("a replayed command was not rejected")
        if kind != "foreign" and not row["warning_lamp_frames"]:
            out.append("the controller never lit its warning lamp")
        # a replayed command is a byte-exact copy of the controller's own: only the plant can tell
        if kind != "replay" and command_sent and ctrl.get("foreign_sender_on_command_ids", 0) < command_sent:
            out.append("the controller did not flag every foreign frame on its command IDs")
        # the claim is the controller's: it still answers every cycle (the plant's own misses
        # here measure the third node's CPU load on the host, reported)
        answered = (row["controller_latency_us"]["count"] or 0) / (plant.get("steps", 0) + 1)
        if answered < 0.99:
            out.append(f"under a third node the controller answered {answered:.1%} of cycles")
        if bd > 1.02 and not is_flood(case):  # a flood's BD is a timing claim
            out.append(f"BD/BD_min {bd} > 1.02 under a third node's frames (a bad frame was applied?)")
    if case.kill == "plant":
        # judged less the host's part (a descheduled controller wakes late; its raw figure is a timing claim)
        own_ms = ((ctrl.get("watchdog_detection_own") or {}).get("max_us") or 0.0) / 1000.0
        limit_ms = watchdog_limit_ms(cfg, ctrl)
        if ctrl.get("passive_episodes", 0) < 1 or own_ms > limit_ms:
            out.append(f"the controller did not go passive within {limit_ms:.0f} ms of its own time")
        if not row["warning_lamp_frames"]:
            out.append("the controller's status frames never showed the fault")
        if ctrl.get("runs_started") != 2 or row["missed_commands_pct"] > 50.0:
            out.append("the controller did not serve the new plant")
    if case.kill == "controller":
        limit_ms = (cfg.timeout_cycles + 1) * 1000.0 / cfg.rate_hz + 5.0
        killed = row["kill_episode"]
        if killed is None:
            out.append("the plant did not fall back to base braking after the kill")
        else:
            if killed["after_s"] * 1000.0 > limit_ms:
                out.append(f"the plant fell back after {killed['after_s'] * 1000:.1f} ms > {limit_ms:.0f} ms")
            if killed["regained_at_s"] is None:
                out.append("ABS did not come back with the new controller")
    return out
