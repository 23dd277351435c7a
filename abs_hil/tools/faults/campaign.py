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

import yaml

from abs_hil.contract import secoc_fd
from abs_hil.contract.codec import RUN_COMMANDS, SENSOR_MESSAGES, Codec
from abs_hil.nodes.bus import BusSpec
from abs_hil.nodes.controller_node import ServiceConfig
from abs_hil.nodes.logs import ReadStatus, read_frames
from abs_hil.nodes.loop import RunConfig, controller_config, default_gains
from abs_hil.nodes.plant_node import PlantNodeConfig
from abs_hil.nodes.realtime import default_spin_us, host_cpu_ticks, host_steal_pct
from abs_hil.tools.faults.cases import CampaignConfig, FaultCase
from abs_hil.tools.faults.dtcs import case_dtcs, clear_dtcs
from abs_hil.tools.faults.matrix import matrix_row
from abs_hil.tools.runner import Recording, controller_args, plant_args
from plant_emulator.scenario import load_scenario, scenario_path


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
    run = RunConfig(controller=cfg.algo, control_period_s=1.0 / cfg.rate_hz, algo_params=cfg.algo_params)
    return ServiceConfig(
        algo=cfg.algo,
        controller=controller_config(run, default_gains(scenario, cfg.algo)),
        watchdog_cycles=cfg.watchdog_cycles,
        output=run.resolved_output,
        spin_us=default_spin_us(),
        dbc=cfg.dbc,
        send_estimates=True,
        secoc=cfg.secoc_key is not None,
        secoc_key=cfg.secoc_key,
        fd=bool(cfg.bus_a.option("fd")),
        dtc_file=str((cfg.out_dir / "dtc.json").resolve()),  # kept over the cases and a restart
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
        secoc=cfg.secoc_key is not None,
        secoc_key=cfg.secoc_key,
        fd=bool(cfg.bus_a.option("fd")),
    )


def controller_command(cfg: CampaignConfig, spec: BusSpec) -> list[str]:
    """``abs-hil controller`` as the campaign starts it on ``spec``."""
    return ["controller", *controller_args(spec, cfg.scenario, campaign_service(cfg))]


def plant_command(cfg: CampaignConfig, scenario: str | None = None) -> list[str]:
    """``abs-hil plant`` as the campaign starts it on bus A (on ``scenario``, a case's own
    file, or the campaign's)."""
    return ["plant", *plant_args(cfg.bus_a, scenario or cfg.scenario, campaign_plant(cfg))]


def third_node_command(cfg: CampaignConfig, case: FaultCase) -> list[str]:
    """``abs-hil inject`` as a case's third node: started before the plant, it sends from
    ``THIRD_NODE_AT_S`` into the stop for ``THIRD_NODE_FOR_S``, within the stop on any host
    (the stop lasts 3.7 s or more), so that both nodes hear every frame it sends."""
    kind, messages, rate = case.third_node
    args = ["inject", *cfg.bus_a.to_args("on"), "--send", kind, "--format", "json", "--seed", str(cfg.seed)]
    args += ["--at", repr(THIRD_NODE_AT_S), "--duration", repr(THIRD_NODE_FOR_S)]
    return args + (["--messages", messages] if messages else []) + (["--rate", repr(rate)] if rate else [])


def faulted_scenario(cfg: CampaignConfig, case: FaultCase, case_dir: Path) -> str | None:
    """A sensor-fault case's scenario: the campaign's, with the case's ``faults:``, written
    beside its log (None for a case without sensor faults)."""
    if not case.sensor_faults:
        return None
    data = yaml.safe_load(scenario_path(cfg.scenario).read_text(encoding="utf-8"))
    data["faults"] = [
        {"t_s": f.t_s, "sensor": f.sensor, "kind": f.kind, **({"size": f.size} if f.size else {})}
        for f in case.sensor_faults
    ]
    path = case_dir / "scenario.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False), encoding="utf-8")
    return str(path)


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
    frames with the warning lamp on, AbsVehicleEstimate frames saying ABS is off, and the
    plant's longest silence within a run [ms]
    (RunControl start to a sensor message's first frame, then between its frames, or to the
    next start if the run never stopped; by the kernel's receive stamps)."""
    codec, status = Codec(dbc), ReadStatus()
    status_id, run_id = codec.frame_id("ControllerStatus"), codec.frame_id("RunControl")
    estimate_id, abs_off = codec.frame_id("AbsVehicleEstimate"), 0
    cycle_ids = {codec.frame_id(name) for name in SENSOR_MESSAGES}
    lamp, gap_max, last = 0, 0.0, {}
    start, stop = RUN_COMMANDS["start"], RUN_COMMANDS["stop"]
    for frame in read_frames(path, status):
        frame = secoc_fd.authentic(codec, frame)  # an FD secured frame: its authentic PDU
        frame_id = frame.arbitration_id
        if frame_id in cycle_ids:
            if frame_id in last:
                gap_max = max(gap_max, frame.timestamp - last[frame_id])
                last[frame_id] = frame.timestamp
        elif frame_id == status_id and (d := codec.decode(frame)) is not None:
            lamp += int(d.signals["WarningLamp"])
        elif frame_id == estimate_id and (d := codec.decode(frame)) is not None:
            abs_off += int(d.signals["AbsOff"])
        elif frame_id == run_id and (d := codec.decode(frame)) is not None:
            command = int(d.signals["Command"])
            if command == start:
                if last:  # a run with no stop: its plant went silent (killed) until this one began
                    gap_max = max(gap_max, frame.timestamp - min(last.values()))
                last = dict.fromkeys(cycle_ids, frame.timestamp)
            elif command == stop:
                last = {}
    return {"warning_lamp_frames": lamp, "sensor_silence_max_ms": round(gap_max * 1000.0, 2), "abs_off_frames": abs_off}


def _drive(run: _Case, recording: Recording) -> dict:
    cfg, case = run.cfg, run.case
    gateway = None
    controller_bus = cfg.bus_a
    if case.gateway:
        sides = [*cfg.bus_a.to_args("a"), *cfg.bus_b.to_args("b")]
        flags = [*case.gateway, "--seed", str(cfg.seed), "--format", "json"]
        gateway = run.start("gateway", ["inject", *sides, *flags], ready="injecting")
        controller_bus = cfg.bus_b
    controller = run.start("controller", controller_command(cfg, controller_bus), ready="serving")
    diag_ids = campaign_service(cfg).diag_ids
    cleared = clear_dtcs(controller_bus, diag_ids) if cfg.clear_dtcs else None
    third = None
    if case.third_node is not None:
        third = run.start("third_node", third_node_command(cfg, case), ready="abs-hil inject:", nice=THIRD_NODE_NICE)
    scenario = faulted_scenario(cfg, case, run.dir)
    plant = run.start("plant", plant_command(cfg, scenario), ready="abs-hil plant:")
    cpu_at_start = host_cpu_ticks()
    killed_at = restart_margin_s = None
    second = None
    if case.kill is not None:
        time.sleep(cfg.kill_after_s)
        victim = plant if case.kill == "plant" else controller
        killed_at = time.monotonic()  # the machine's clock, which the plant stamps its fallbacks with
        victim.proc.send_signal(signal.SIGKILL)
        victim.proc.wait()
        time.sleep(cfg.restart_after_s)
        if case.kill == "plant":
            plant = second = run.start("plant_2", plant_command(cfg, scenario), ready="abs-hil plant:")
        else:
            controller = second = run.start("controller_2", controller_command(cfg, controller_bus), ready="serving")
            served_at, plant_ran = time.monotonic(), plant.proc.poll() is None
    try:
        plant.proc.wait(timeout=120.0)
    except subprocess.TimeoutExpired:
        raise CampaignError(f"{case.name}: the plant did not finish within 120 s") from None
    if case.kill == "controller":  # how much of the stop the new controller had
        restart_margin_s = round(time.monotonic() - served_at, 3) if plant_ran else 0.0
    steal = host_steal_pct(cpu_at_start, host_cpu_ticks())
    if third is not None:
        try:
            third.proc.wait(timeout=10.0)
        except subprocess.TimeoutExpired:  # it never heard the run start: its summary says it sent nothing
            run.stop(third)
    time.sleep(0.2)
    read = case_dtcs(controller_bus, diag_ids, cfg.clear_dtcs)
    for node in (controller, gateway):
        if node is not None:
            run.stop(node)
    failures = [
        f"{n.name} failed: {n.last_error()}"
        for n in run.nodes
        if n.proc.returncode not in (0, -signal.SIGKILL) or (n.proc.returncode == 0 and n.summary() is None)
    ]
    tester_frames = read.frames_sent + (cleared.frames_sent if cleared else 0)
    on_a = controller_bus == cfg.bus_a
    sent_on_a = _sent_on_a(run, on_a)
    if sent_on_a is not None and on_a:  # behind the gateway, it forwards them and counts them
        sent_on_a += tester_frames
    return {
        "plant": plant.summary(),
        "controller": controller.summary(),
        "sent_on_a": sent_on_a,
        "gateway": gateway.summary() if gateway else None,
        "third_node": third.summary() if third else None,
        "host_steal_pct": steal,
        "restarted": second is not None,
        "killed_at": killed_at,
        "restart_margin_s": restart_margin_s,
        "failures": failures,
        "dtcs": read.dtcs,
        "dtc_error": (cleared.error if cleared else None) or read.error,
        "tester_frames": tester_frames,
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


#: The third node's niceness. On a bench it is another ECU with a CPU of its own; here it
#: shares the nodes' cores (at 5000 frames/s about a fifth of one), and its CPU time must not
#: count as the controller's latency. Its rate is measured (``frames_per_s``), not assumed.
THIRD_NODE_NICE = 19
#: When a third node sends, from a stop's start [s], and for how long [s].
THIRD_NODE_AT_S, THIRD_NODE_FOR_S = 0.5, 2.0
