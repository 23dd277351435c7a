"""``abs-hil run``: plant and controller on one bus, one stop, one KPI summary.

On python-can's in-process ``virtual`` interface (the embedded default, no CAN needed) the
two nodes run in this process (lockstep: taking turns in one thread; realtime: two
threads); on any other bus as two OS processes
(``abs-hil controller`` and ``abs-hil plant``), exactly as a user would start them.
"""

from __future__ import annotations

import json
import os
import select
import signal
import subprocess
import sys
import threading
import time
import uuid
from collections.abc import Sequence
from dataclasses import dataclass, field

from abs_hil.contract.codec import Codec
from abs_hil.controllers import gains_for
from abs_hil.nodes.bus import BusSpec, open_bus
from abs_hil.nodes.controller_node import ControllerService, ServiceConfig, controller_filter_ids
from abs_hil.nodes.logs import RecordStats, open_writer, record
from abs_hil.nodes.loop import RunResult
from abs_hil.nodes.options import node_args
from abs_hil.nodes.plant_node import PlantNode, PlantNodeConfig
from plant_emulator.scenario import Scenario


class Recording:
    """A logger thread recording the run's bus to a file (python-can's writer for its suffix)."""

    def __init__(self, spec: BusSpec, path: str | None, dbc: str | None) -> None:
        self.path = path
        self.stats: RecordStats | None = None
        self.error: str | None = None
        if path is None:
            return
        open_writer(path).stop()  # a path that cannot be written fails before any node starts
        self._bus = open_bus(spec)
        self._codec = Codec(dbc)
        self._stop = threading.Event()
        ready = threading.Event()
        self._thread = threading.Thread(target=self._record, args=(ready,), name="abs-hil-log", daemon=True)
        self._thread.start()
        ready.wait(5.0)

    def _record(self, ready: threading.Event) -> None:
        try:
            self.stats = record(self._bus, self.path, self._stop, self._codec, ready=ready)
        except Exception as exc:  # the run goes on; the summary says the log failed
            self.error = f"{type(exc).__name__}: {exc}"
            ready.set()

    def finish(self) -> dict | None:
        """Stop recording (after the bus has gone quiet for a moment) and summarise."""
        if self.path is None:
            return None
        time.sleep(0.1)
        self._stop.set()
        self._thread.join(10.0)
        self._bus.shutdown()
        out = {"path": self.path, **(self.stats.summary() if self.stats else {})}
        if self.error:
            out["error"] = self.error
        return out


class NodeFailed(Exception):
    """A node crashed or exited non-zero; the message is one line."""


@dataclass
class RunOutcome:
    """The run's KPI summary (as ``simulate`` prints it) and the nodes' own summaries."""

    summary: dict
    failures: list[str] = field(default_factory=list)
    result: RunResult | None = None  # the plant's record of the stop (threads: it ran here)

    @property
    def ok(self) -> bool:
        return not self.failures


def lockstep_broken(plant: dict, plant_cfg: PlantNodeConfig, stop: threading.Event) -> list[str]:
    """A lockstep stop in which the plant went on without a cycle's command (a node held up
    or silent longer than the lockstep timeout) is no longer the offline loop's: say so,
    unless the stop was asked to end (its last cycle then has no answer)."""
    missing = plant.get("missing_commands", 0)
    if plant_cfg.mode != "lockstep" or not missing or stop.is_set():
        return []
    return [
        f"lockstep: {missing} cycles went on without the controller's command (none came within "
        f"{plant_cfg.lockstep_timeout_s:g} s): this stop is not the offline loop's"
    ]


def _label(summary: dict, service_cfg: ServiceConfig) -> dict:
    summary["controller"] = service_cfg.algo
    summary["gains"] = gains_for(service_cfg.algo, list(service_cfg.controller.gains))
    summary["tire_model_error"] = service_cfg.controller.tire_model_error
    return summary


def run_in_process(
    scenario: Scenario,
    service_cfg: ServiceConfig,
    plant_cfg: PlantNodeConfig,
    stop: threading.Event,
    channel: str | None = None,
    log_path: str | None = None,
) -> RunOutcome:
    """Both nodes in this process on a private python-can ``virtual`` channel (or the one
    given, which other nodes may share). In lockstep one node always waits for the other, so
    they take turns in one thread: the controller is served whenever the plant would wait
    for its command (no interpreter lock handed between threads twice a cycle). In realtime
    the controller serves in a thread of its own, as it would in its own process."""
    spec = BusSpec("virtual", channel or f"abs-hil-{uuid.uuid4().hex[:8]}-run")
    recording = Recording(spec, log_path, plant_cfg.dbc)
    codec_c, codec_p = Codec(service_cfg.dbc), Codec(plant_cfg.dbc)
    bus_c = open_bus(spec, controller_filter_ids(service_cfg, codec_c))
    bus_p = open_bus(spec, [codec_p.frame_id(n) for n in plant_cfg.listens])
    service = ControllerService(bus_c, service_cfg, codec_c)
    failures: list[str] = []
    try:
        if plant_cfg.mode == "lockstep":
            result = _lockstep_in_one_thread(service, PlantNode(bus_p, scenario, plant_cfg, codec_p), stop, failures)
        else:
            result = _realtime_in_two_threads(service, PlantNode(bus_p, scenario, plant_cfg, codec_p), stop, failures)
    finally:
        bus_c.shutdown()
        bus_p.shutdown()
    summary = _label(result.summary(), service_cfg)
    summary["controller_node"] = service.summary()
    summary["sensor_monitoring"] = summary["controller_node"]["sensor_monitoring"]
    summary["log"] = recording.finish()
    failures += lockstep_broken(summary["plant"], plant_cfg, stop)
    return RunOutcome(summary, failures, result)


def _lockstep_in_one_thread(
    service: ControllerService, plant: PlantNode, stop: threading.Event, failures: list[str]
) -> RunResult:
    def serve() -> None:
        try:
            service.poll()
        except Exception as exc:  # a node failure must not take the run down silently
            failures.append(f"controller failed: {type(exc).__name__}: {exc}")
            plant.bus.idle = None  # the controller is gone: the plant meets silence, as on a bus

    service.warm_up()
    plant.bus.idle = serve
    result = plant.run(stop)
    plant.bus.idle = None
    serve()  # the stop, which the plant sent last
    return result


def _realtime_in_two_threads(
    service: ControllerService, plant: PlantNode, stop: threading.Event, failures: list[str]
) -> RunResult:
    stop_controller = threading.Event()

    def serve() -> None:
        try:
            service.serve(stop_controller)
        except Exception as exc:  # a node failure must not take the run down silently
            failures.append(f"controller failed: {type(exc).__name__}: {exc}")

    thread = threading.Thread(target=serve, name="abs-hil-controller", daemon=True)
    thread.start()
    try:
        return plant.run(stop)
    finally:
        stop_controller.set()
        thread.join(timeout=5.0)


def _child_command(subcommand: str, args: list[str]) -> list[str]:
    return [sys.executable, "-m", "abs_hil", subcommand, *args]


def scenario_args(scenario_arg: str, overrides: Sequence[str] = ()) -> list[str]:
    """--scenario and its --set KEY=VALUE values, as a child node takes them."""
    return ["--scenario", scenario_arg, *(arg for text in overrides for arg in ("--set", text))]


def controller_args(spec: BusSpec, scenario_arg: str, cfg: ServiceConfig, overrides: Sequence[str] = ()) -> list[str]:
    """``abs-hil controller``'s arguments for this config (its nominal vehicle from the scenario)."""
    return [*spec.to_args(), *scenario_args(scenario_arg, overrides), *node_args(cfg), "--format", "json"]


def plant_args(spec: BusSpec, scenario_arg: str, cfg: PlantNodeConfig, overrides: Sequence[str] = ()) -> list[str]:
    """``abs-hil plant``'s arguments for this config."""
    return [*spec.to_args(), *scenario_args(scenario_arg, overrides), *node_args(cfg), "--format", "json"]


def _last_line(text: str) -> str:
    lines = [line for line in text.strip().splitlines() if line.strip()]
    return lines[-1] if lines else "(no output)"


def run_in_processes(
    scenario: Scenario,
    scenario_arg: str,
    spec: BusSpec,
    service_cfg: ServiceConfig,
    plant_cfg: PlantNodeConfig,
    stop: threading.Event,
    timeout_s: float,
    log_path: str | None = None,
    realtime: tuple[list[str], list[str]] = ([], []),
    overrides: Sequence[str] = (),
) -> RunOutcome:
    """Controller and plant as two OS processes on the given bus (the log recorded here);
    ``realtime`` holds extra arguments for the plant and the controller (--rt-priority, --cpu),
    ``overrides`` the scenario's --set values, which both take. The plant starts once the
    controller serves: its start-up (the compiled law loaded, or compiled after an edit: 12 s
    here) may take longer than the plant waits for it (``--wait-controller``)."""
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    recording = Recording(spec, log_path, plant_cfg.dbc)
    failures: list[str] = []
    controller = subprocess.Popen(
        _child_command("controller", [*controller_args(spec, scenario_arg, service_cfg, overrides), *realtime[1]]),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
        start_new_session=True,
    )
    plant: subprocess.Popen | None = None
    try:
        early_err, late = _await_line(controller, "serving", stop, timeout_s)
        if late is not None:  # the plant then runs on base braking, as it would alone
            failures.append(late)
        plant = subprocess.Popen(
            _child_command("plant", [*plant_args(spec, scenario_arg, plant_cfg, overrides), *realtime[0]]),
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            env=env,
            start_new_session=True,
        )
        plant_out, plant_err = _wait("plant", plant, stop, timeout_s)
        if controller.poll() is not None:
            failures.append(f"controller exited early with code {controller.returncode}")
        controller.send_signal(signal.SIGINT)
        ctrl_out, ctrl_err = _wait("controller", controller, threading.Event(), 10.0)
        ctrl_err = early_err + ctrl_err
    finally:
        for proc in (plant, controller):
            if proc is not None and proc.poll() is None:
                proc.kill()
                proc.wait()
        log_summary = recording.finish()
    if plant.returncode != 0:
        raise NodeFailed(f"plant failed (exit {plant.returncode}): {_last_line(plant_err)}")
    summary = _label(json.loads(plant_out), service_cfg)
    summary["log"] = log_summary
    if controller.returncode == 0 and not failures:
        summary["controller_node"] = json.loads(ctrl_out)
        summary["sensor_monitoring"] = summary["controller_node"].get("sensor_monitoring")
    else:
        if controller.returncode != 0:
            failures.append(f"controller failed (exit {controller.returncode}): {_last_line(ctrl_err)}")
        summary["controller_node"] = None
    failures += lockstep_broken(summary["plant"], plant_cfg, stop)
    return RunOutcome(summary, failures)


def _await_line(proc: subprocess.Popen, text: str, stop: threading.Event, timeout_s: float) -> tuple[str, str | None]:
    """Read the controller's stderr until it writes ``text``: what it wrote, and, if it was
    not ready within ``timeout_s``, why (None: it served, or it exited, which the run reports
    after the plant's stop). A stop request raises NodeFailed: no plant starts."""
    seen, deadline, fd = b"", time.monotonic() + timeout_s, proc.stderr.fileno()
    while text.encode() not in seen:
        remaining = deadline - time.monotonic()
        if stop.is_set():
            raise NodeFailed("the run was stopped before the controller served")
        if remaining <= 0.0:
            return seen.decode(errors="replace"), f"the controller did not serve within {timeout_s:g} s"
        if select.select([fd], [], [], min(remaining, 0.1))[0]:
            chunk = os.read(fd, 65536)  # raw: nothing left in a text buffer that select cannot see
            if not chunk:  # the end of its output: it exited (its code is reported after the stop)
                return seen.decode(errors="replace"), None
            seen += chunk
    return seen.decode(errors="replace"), None


def _wait(name: str, proc: subprocess.Popen, stop: threading.Event, timeout_s: float) -> tuple[str, str]:
    """Wait for a child, forwarding a stop request as SIGINT; kill it past the timeout."""
    deadline_checks, forwarded = max(1, int(timeout_s / 0.1)), False
    for _ in range(deadline_checks):
        try:
            return proc.communicate(timeout=0.1)
        except subprocess.TimeoutExpired:
            if stop.is_set() and not forwarded:  # once; the caller's event stays set
                proc.send_signal(signal.SIGINT)
                forwarded = True
    proc.kill()
    proc.communicate()
    raise NodeFailed(f"{name} did not finish within {timeout_s:g} s and was killed")
