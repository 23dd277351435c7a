"""The ABS controller as a long-running CAN service.

It runs the same controller code as the offline loop on each complete sensor cycle and
sends the command at once; sends its status frame at its own cycle; goes passive (stops
commanding, flags the fault) after ``watchdog_cycles`` control periods without a valid
sensor cycle, or ``DRIVER_DEMAND_STALE_CYCLES`` of DriverBrakeDemand's cycles without a
fresh driver demand, and active again when they return; resets for each run on RunControl
start; and never acts on a rejected frame.

RunControl is a protected, stateful message (docs/bus.md): while a run is active (its
sensor cycles come) a ``start`` or ``reset`` is ignored and counted, and a ``stop`` must carry
the run's RunId and a counter ahead of the run's last RunControl; between runs a ``start``
opens a new sequence (a restarted plant may begin at any counter). Its CyclePeriod is
taken only within ``CYCLE_PERIOD_US`` and, from a realtime plant, only while the sensor
frames' own cadence agrees with it (``CADENCE_TOLERANCE``); otherwise the run is refused.
"""

from __future__ import annotations

import dataclasses
import gc
import math
import os
import sys
import threading
import time
import traceback
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import can

from abs_hil import __version__
from abs_hil.contract import codec as c
from abs_hil.contract import diagnostics as diag
from abs_hil.contract import secoc, secoc_fd
from abs_hil.contract.messages import VehicleEstimate
from abs_hil.controllers import Controller, ControllerConfig, Measurement, gains_for, make_controller, params_of
from abs_hil.controllers.guard import ControllerError, failure, refusal
from abs_hil.nodes.bus import OTHER_CLOCK_S, receive_drops
from abs_hil.nodes.diagnosis import DtcMonitor, Findings
from abs_hil.nodes.dtc import DtcMemory
from abs_hil.nodes.realtime import no_gc_pauses
from abs_hil.nodes.stats import Histogram, StepTiming
from abs_hil.nodes.uds.server import TASK_PERIOD_S, UdsServer
from abs_hil.nodes.uds.transport import IsoTpEndpoint

#: In lockstep a cycle has no fixed wall-clock length: the watchdog counts cycles of this length.
LOCKSTEP_WATCHDOG_PERIOD_S = 0.05

#: The longest single wait for a frame: ``stop`` is looked at least this often.
BUS_WAIT_S = 0.05

#: How many of its own recent command payloads the controller remembers.
OWN_PAYLOADS = 512
#: After this many of DriverBrakeDemand's cycles (its DBC cycle time) without one, the driver's
#: demand is stale: the controller goes passive and the plant brakes on the driver's own.
DRIVER_DEMAND_STALE_CYCLES = 5
#: A run with no stop is over after this many watchdog times of sensor silence, at least RUN_LAPSE_S.
RUN_LAPSE_WATCHDOGS, RUN_LAPSE_S = 10, 0.25
#: The cycle periods a RunControl may state [us]: 4 kHz to 20 Hz.
CYCLE_PERIOD_US = (250, 50_000)
#: The sensor cycles whose intervals judge a realtime run's stated period, and how far their
#: median may lie from it (a fraction of the period).
CADENCE_CYCLES, CADENCE_TOLERANCE = 16, 0.25
#: How RunControl frames are turned away, as counted in the summary.
RUN_CONTROL_CAUSES = (
    "start_mid_run",
    "reset_mid_run",
    "other_run_id",
    "repeated_counter",
    "stale_counter",
    "period_out_of_bounds",
    "period_mismatch",
)

#: IDs the controller listens to (its own command IDs too: to catch a third node using them).
LISTEN = ("RunControl", *c.SENSOR_MESSAGES, "DriverBrakeDemand", "PlantStatus", *c.COMMAND_MESSAGES)


@dataclass(frozen=True)
class ServiceConfig:
    """How the controller service runs."""

    algo: str = field(default="smc-ndob", metadata={"flag": "--algo"})
    controller: ControllerConfig = field(default_factory=ControllerConfig)
    watchdog_cycles: int = field(default=3, metadata={"flag": "--watchdog-cycles"})
    # a sensor frame missing from a cycle may be replaced by one this many cycles old
    hold_cycles: int = field(default=1, metadata={"flag": "--hold-cycles"})
    # or "valve": ValveModeCommand from the controller's pressure estimate
    output: str = field(default="torque", metadata={"flag": "--output"})
    status_period_s: float = 0.02  # ControllerStatus and the estimate frames
    # realtime plant: poll, not sleep, from this long before a sensor cycle is due
    spin_us: float = field(default=0.0, metadata={"flag": "--spin"})
    dbc: str | None = field(default=None, metadata={"flag": "--dbc"})
    # send its estimate to the bench (AbsVehicleEstimate, AbsLoadEstimate) with its status
    send_estimates: bool = field(default=False, metadata={"flag": "--send-estimates"})
    # authenticated commands and RunControl (contract/secoc.py), the key from this file or $ABS_HIL_SECOC_KEY
    secoc: bool = field(default=False, metadata={"flag": "--secoc"})
    secoc_key: str | None = field(default=None, metadata={"flag": "--secoc-key"})
    # the bus is CAN FD (the bus's own --fd): secured frames in the FD layout (contract/secoc_fd.py)
    fd: bool = False
    # the DTC memory's file (kept across restarts); None: in this process's memory only
    dtc_file: str | None = field(default=None, metadata={"flag": "--dtc-file"})
    # UDS over ISO-TP: physical request, response and functional request IDs
    diag_ids: tuple[int, int, int] = field(
        default=(diag.REQUEST_ID, diag.RESPONSE_ID, diag.FUNCTIONAL_ID), metadata={"flag": "--diag-ids"}
    )
    vin: str = "ABSHILBENCH000001"

    @property
    def spin_s(self) -> float:
        return self.spin_us * 1e-6


def controller_listens(cfg: ServiceConfig) -> tuple[str, ...]:
    """The messages the service takes (its bus's receive filters): ``LISTEN``, less the
    bench's truth frames unless it runs on truth inputs. An ECU never wakes for them."""
    listen = tuple(name for name in LISTEN if cfg.controller.truth_inputs or name not in c.TRUTH_MESSAGES)
    return (*listen, secoc.AUTHENTICATOR["RunControl"]) if cfg.secoc and not cfg.fd else listen


def controller_filter_ids(cfg: ServiceConfig, codec: c.Codec) -> list[int]:
    """The CAN IDs of the service's receive filters: its messages and its UDS requests."""
    request_id, _, functional_id = cfg.diag_ids
    return [codec.frame_id(n) for n in controller_listens(cfg)] + [request_id, functional_id]


class ControllerService:
    """One controller node on one bus; ``serve`` until ``stop`` is set."""

    def __init__(self, bus: can.BusABC, cfg: ServiceConfig, codec: c.Codec | None = None) -> None:
        self.bus = bus
        self.cfg = cfg
        self.codec = codec or c.Codec(cfg.dbc)
        key = secoc.load_key(cfg.secoc_key) if cfg.secoc else None  # SecOcError: one line, never the key
        self.signer, self.verifier = secoc_fd.endpoints(self.codec, key, cfg.fd)
        self.control_period_s = cfg.controller.control_period_s  # until a RunControl states the plant's
        self.controller: Controller = make_controller(cfg.algo, cfg.controller, cfg.output)
        self.controller.estimator.run_start_seen = False  # until a RunControl start says a stop begins
        self.assembler = c.SensorAssembler(self.control_period_s, cfg.hold_cycles, cfg.controller.truth_inputs)
        self.state = "passive"
        self.run_id = 0
        self.cycles = 0
        self.commands_sent = 0
        self.runs_started = 0
        self.in_run = False  # between a run's start (or its first sensor cycle) and its stop
        self.passive_episodes = 0
        self.send_errors = 0
        self.frames_sent = 0
        self.receive_drops: int | None = None  # the kernel's, by the end of serving (None: not told)
        self.latency = Histogram()
        self.step_timing = StepTiming(self.control_period_s)  # the law's step, against the cycle
        self.detection_delays = Histogram(limit_s=1.0)  # last sensor cycle -> passive
        # the same less the host's part: how much later than asked the wait before the trip returned
        self.detection_own = Histogram(limit_s=1.0)
        self._woke_late = 0.0
        self.faults_seen: Counter[str] = Counter()
        self._flags_since_status = 0
        self._last_sensor = -1.0  # monotonic s when the last sensor cycle was processed
        self._last_sensor_rx = 0.0  # its arrival on the bus (the frame's timestamp; 0: none)
        self._last_arrival = -1.0  # that arrival on the monotonic clock (estimated)
        self._timed_out = False  # the watchdog tripped, and no sensor cycle came since
        # our recent command payloads, oldest first: a backlog of looped-back frames (a node
        # descheduled for a while) must not read as a foreign sender
        self._sent_payloads: dict[bytes, None] = {}
        self._own_command_ids = {self.codec.frame_id(n) for n in c.COMMAND_MESSAGES}
        self.plant_mode = "realtime"  # as the plant announces it in PlantStatus
        self._estimate_counter: int | None = None  # the sensor cycle the last estimate is of
        self._next_status = time.monotonic()  # when ControllerStatus is next due (monotonic s)
        self.run_control_rejected: Counter[str] = Counter()  # by cause (RUN_CONTROL_CAUSES)
        self._run_control_counter: int | None = None  # the run's last accepted RunControl counter
        self._cadence: list[float] = []  # a realtime run's first sensor-cycle intervals [s]
        self._cycle_end: tuple[float, int] | None = None  # the last InertialSensor's receive time and counter
        self._period_refused = False  # the run's stated period disagreed with the cadence
        self._served_in_run = False  # a sensor cycle came since the run's start
        self._run_known = False  # a start or reset said the run's id (not so for a node started mid-stop)
        demand = self.codec.db.get_message_by_name("DriverBrakeDemand").cycle_time or 20
        self.driver_demand_stale_s = DRIVER_DEMAND_STALE_CYCLES * demand / 1000.0
        self.driver_demand_stale_cycles = 0  # sensor cycles not answered: the driver's demand stale
        self.driver_demand_stale_episodes = 0
        self.too_old_to_answer = 0  # sensor cycles that had waited too long to answer
        #: the law's own code (a plug-in's) raised, by method; after that the run goes unanswered
        self.user_code_errors: Counter[str] = Counter()
        self._law_failed = False
        #: commands the guard refused (controllers/guard.py), by cause: never sent
        self.commands_refused: Counter[str] = Counter()
        self._torque_limit_nm = float(self.codec.ranges["BrakeTorqueCommand"][c.BRAKE_TORQUES[0]][1])
        self.clock_s = 0.0  # the ECU's clock at its last complete sensor cycle
        self._demand_stale = False
        self._lamp = 0  # as the last ControllerStatus said
        self._last_valves = (0, 0, 0, 0)  # the last command's valve modes (torque output: apply)
        self._last_step_s = 0.0
        self._diag_pending = False  # ISO-TP frames received and not yet served
        self._diag_turn_s = -math.inf  # when the server's last turn after a sensor cycle was
        self.diag_time = Histogram(limit_s=0.01)  # each turn of the UDS server that served a frame
        # diagnostics: the DTC memory, its operation cycles, the UDS server on its own IDs
        self.dtc_memory = DtcMemory(Path(cfg.dtc_file) if cfg.dtc_file else None)
        if self.dtc_memory.load_problem:
            print(f"abs-hil controller: {self.dtc_memory.load_problem}", file=sys.stderr)
        self.dtc_monitor = DtcMonitor(self.dtc_memory, monitored=not cfg.controller.truth_inputs)
        self.dtc_changes: list[tuple[float, str]] = []  # (run time, DTC) whose status changed
        self.isotp = IsoTpEndpoint(self._send_diag, cfg.diag_ids)
        self.uds = UdsServer(self, self.dtc_memory)
        self._sync_timing()

    # --- the loop -------------------------------------------------------------------
    def serve(self, stop: threading.Event, ready: Callable[[], None] | None = None) -> None:
        """Serve until ``stop`` is set; the cyclic GC runs only between runs. ``ready`` is
        called once the service can answer at once (after the start-up collection)."""
        self.warm_up()
        with no_gc_pauses():
            if ready is not None:
                ready()
            self._serve(stop)
        self.receive_drops = receive_drops(self.bus)

    def warm_up(self) -> None:
        """Pay the codec's and the law's one-off costs now, not on the first cycle."""
        self.codec.warm_up()
        self.controller.warm_up()

    def poll(self) -> None:
        """Serve without waiting: every frame queued now, and the status and the watchdog as
        they fall due. A lockstep plant in the same thread calls it whenever it would wait
        (the bus's ``idle``), in place of ``serve`` in a thread of its own."""
        while self._serve_once(0.0):
            pass

    def _serve(self, stop: threading.Event) -> None:
        self._next_status = time.monotonic()  # the first status at once
        while not stop.is_set():
            self._serve_once(BUS_WAIT_S)

    def _serve_once(self, max_wait_s: float) -> bool:
        """Send the status if due, wait for one frame (at most ``max_wait_s``, less if the
        status or the watchdog falls due sooner), handle it, check the watchdog; True if a
        frame was handled."""
        now = time.monotonic()
        watchdog = self.watchdog_s
        # equivalent mutant: > for >= (a status a clock tick later)
        if now >= self._next_status:  # pragma: no mutate
            self._send_status()
            self._next_status = max(self._next_status + self.cfg.status_period_s, now)
        wait = self._next_status - now
        watching = self.in_run and not self._timed_out  # active, or started and awaiting a cycle
        if watching:
            wait = min(wait, self._last_sensor + watchdog - now, self._until_polling(now))
        timeout = max(0.0, min(wait, max_wait_s))
        frame = self.bus.recv(timeout=timeout)
        # a descheduled process returns from its wait late: the host's delay, not the watchdog's
        self._woke_late = max(0.0, time.monotonic() - now - timeout)
        if frame is not None:
            self.handle(frame)
        # equivalent mutants (< for <=, 1.0 for 0.0): yielding is a courtesy to a node sharing
        # the CPU, and no function depends on when it happens
        elif wait <= 0.0:  # pragma: no mutate
            os.sched_yield()  # polling: a node sharing this CPU (the plant, say) still gets it
        # checked after every frame, not only on silence: other traffic (a flood, our own
        # looped-back frames) must not keep the watchdog from tripping
        silence = self._sensor_silence(frame) if watching and self.in_run else 0.0
        # equivalent mutant: >= for > (a trip a clock tick earlier)
        if silence > watchdog:  # pragma: no mutate
            if frame is None and (late := self.bus.recv(timeout=0.0)) is not None:
                self.handle(late)  # it came while we were descheduled after the wait: no silence
                return True
            self._go_passive(silence)
        return frame is not None

    def _until_polling(self, now: float) -> float:
        """Seconds until the service should poll the bus rather than sleep in it (0: poll now).

        For a realtime plant it polls from ``spin_s`` before the next sensor cycle is due (a
        period after the last one's arrival on the bus) until a period after that. A lockstep
        plant's next cycle comes as soon as it has our command and has stepped, so it polls
        for ``spin_s`` after each cycle. Waking from a sleep costs tens to hundreds of
        microseconds (measured: p50 88 us, p99 520 us against 12 us and 17 us polling), more
        than a whole cycle's work."""
        if self.cfg.spin_s <= 0.0:
            return math.inf
        if self.plant_mode != "realtime":  # lockstep
            return 0.0 if now <= self._last_sensor + self.cfg.spin_s else math.inf
        period = self.control_period_s
        start = self._last_arrival + period - self.cfg.spin_s
        return max(0.0, start - now) if now <= start + self.cfg.spin_s + period else math.inf

    def _sensor_silence(self, frame: can.Message | None) -> float:
        """Seconds without a sensor cycle, as the bus saw it: up to this frame's arrival, so that
        a backlog the controller catches up on after being descheduled is not a silent plant;
        with nothing received, up to now."""
        if frame is not None and frame.timestamp and self._last_sensor_rx:
            return frame.timestamp - self._last_sensor_rx
        return time.monotonic() - self._last_sensor

    def handle(self, frame: can.Message) -> None:
        """Process one received frame."""
        if frame.arbitration_id in self.isotp.ids:
            self.isotp.feed(frame)
            self._diag_pending = True
            if not self._cycles_due():  # else after a sensor cycle, once a task period
                self._serve_diagnostics()
            return
        if frame.arbitration_id in self._own_command_ids:
            if bytes(frame.data) in self._sent_payloads:
                return  # our own frame looped back (udp_multicast)
            self.faults_seen["foreign_sender"] += 1
            self._flags_since_status |= c.FAULT_FOREIGN
            return
        if self.verifier is not None:
            refused = self.verifier.rejections.total()
            frame = self.verifier.accept(frame)  # RunControl held until its authenticator proves it
            if self.verifier.rejections.total() > refused:
                self._flags_since_status |= c.FAULT_FOREIGN  # a forged or replayed RunControl
            if frame is None:
                return
        before = self.codec.rejected
        d = self.codec.decode(frame)
        if d is None:
            if self.codec.rejected > before:
                self._flags_since_status |= c.FAULT_BY_CAUSE[self.codec.last_rejection]
            return
        if d.name == "RunControl":
            self._run_control(d)
            return
        if d.name == "PlantStatus":
            self.plant_mode = "lockstep" if int(d.signals["PlantMode"]) == c.PLANT_MODES["lockstep"] else "realtime"
            self._sync_timing()
            # the plant's modulator in its failsafe: our commands do not brake, the driver does
            self.controller.actuator_bypassed = int(d.signals["PlantState"]) == c.PLANT_STATES["base_braking"]
            return
        if d.name == c.CYCLE_END:
            self._judge_cadence(d)
        if self._period_refused:
            return
        complete = self.assembler.feed(d)
        if complete is None:
            return
        self._answer_cycle(*complete, frame)
        # the cycle is over (answered or not): the diagnostic task's turn, in its slack
        now = time.monotonic()
        if self._diag_pending and now - self._diag_turn_s >= TASK_PERIOD_S:
            self._diag_turn_s = now
            self._serve_diagnostics()

    def _answer_cycle(
        self, measurement: Measurement, sensor_counter: int, rx_timestamp: float, frame: can.Message
    ) -> None:
        """A complete sensor cycle: the law's step and its command, unless the cycle is stale or refused."""
        self.clock_s = measurement.t
        self._last_sensor = time.monotonic()
        self._served_in_run = self.in_run
        self._last_sensor_rx = frame.timestamp
        queued = time.time() - frame.timestamp  # how long it waited for us (the bus's timestamp)
        # equivalent mutants: <= for < (a wait of exactly 0 subtracts nothing; one of exactly
        # OTHER_CLOCK_S, to the bit, is no real stamp); with them 1.0 for 0.0 is not made
        on_this_clock = 0.0 < queued < OTHER_CLOCK_S  # pragma: no mutate
        self._last_arrival = self._last_sensor - (queued if on_this_clock else 0.0)
        if self._driver_demand_stale(rx_timestamp):
            return
        # a realtime cycle that waited past the counter's span: an answer to it would carry a
        # counter the plant reads as its newest cycle's (k - 16 as k)
        # equivalent mutant: >= for > (a wait of exactly 8 periods, to the bit of time.time())
        past_span = queued > c.STALE_DELTA * self.control_period_s  # pragma: no mutate
        if on_this_clock and self.plant_mode == "realtime" and past_span:
            self.too_old_to_answer += 1
            return
        if self._law_failed:  # its code raised in this run: no command until the next run's start
            self.in_run = self._served_in_run = True
            return
        self.state, self.in_run, self._served_in_run = "active", True, True
        if not self.dtc_monitor.cycle_open:  # met mid-stop: its operation cycle begins now
            self.dtc_monitor.start(self.findings())
        # equivalent mutant: None for False (_timed_out is only ever tested for truth)
        self._timed_out = False  # pragma: no mutate
        began = time.perf_counter()
        try:
            command = self.controller.step(measurement)
        except Exception as exc:  # the law's own code: the service stays up, the plant's watchdog decides
            self._law_raised("step", exc, measurement.t)
            return
        self._last_step_s = time.perf_counter() - began
        self.step_timing.add(self._last_step_s)
        cause = refusal(command, self.cfg.output, self._torque_limit_nm)
        if cause is not None:  # never encoded: this cycle goes unanswered
            self.commands_refused[cause] += 1
            return
        if self.cfg.output == "valve":
            out = c.valve_command_frame(self.codec, sensor_counter, command.valve_modes)
        else:
            out = c.torque_command_frame(self.codec, sensor_counter, command)
        if self.signer is not None:
            frames = self.signer.secure(c.COMMAND_MESSAGES[self.cfg.output == "valve"], out)
        else:
            frames = (out,)
        try:
            for frame in frames:
                self.bus.send(frame)
        except can.CanError:
            self.send_errors += 1
            return
        self.frames_sent += len(frames) - 1  # the command itself is counted below
        payload = bytes(frames[0].data)  # as it comes back looped (udp_multicast)
        self._sent_payloads.pop(payload, None)  # re-sent bytes move to the newest end
        # equivalent mutant: "" for None (an ordered set: the values are never read)
        self._sent_payloads[payload] = None  # pragma: no mutate
        if len(self._sent_payloads) > OWN_PAYLOADS:
            del self._sent_payloads[next(iter(self._sent_payloads))]
        self.frames_sent += 1
        if rx_timestamp:
            self.latency.add(time.time() - rx_timestamp)
        self.cycles += 1
        self.commands_sent += 1
        self._last_valves = command.valve_modes or (0, 0, 0, 0)
        self._estimate_counter = sensor_counter

    def _send_estimate(self, sensor_counter: int, estimate: VehicleEstimate) -> None:
        """The controller's estimate of the last cycle and its sensor verdicts, for the bench
        (with the status, between cycles: it costs the loop nothing)."""
        for frame in c.estimate_frames(self.codec, sensor_counter, estimate):
            try:
                self.bus.send(frame)
                self.frames_sent += 1
            except can.CanError:
                self.send_errors += 1

    @property
    def watchdog_s(self) -> float:
        """Silence after which the controller goes passive: N control periods in realtime,
        N x LOCKSTEP_WATCHDOG_PERIOD_S when the plant runs in lockstep."""
        period = self.control_period_s
        if self.plant_mode == "lockstep":
            period = max(period, LOCKSTEP_WATCHDOG_PERIOD_S)
        return self.cfg.watchdog_cycles * period

    @property
    def run_lapse_s(self) -> float:
        """Sensor silence after which a run is over though no stop came (its plant is gone, and
        a restarted one's start must be served): ``RUN_LAPSE_WATCHDOGS`` watchdog times, at
        least ``RUN_LAPSE_S`` (longer than a lockstep plant's wait for a lost command)."""
        return max(RUN_LAPSE_S, RUN_LAPSE_WATCHDOGS * self.watchdog_s)

    @property
    def run_active(self) -> bool:
        """A run is in progress: started (or met mid-stop), a sensor cycle served, and none
        silent for ``run_lapse_s`` (a watchdog trip alone does not end it: a replayed start
        in a host's stall must not reset the stop)."""
        return self.in_run and self._served_in_run and time.monotonic() - self._last_sensor < self.run_lapse_s

    def _refuse_run_control(self, cause: str, flag: int) -> None:
        self.run_control_rejected[cause] += 1
        self._flags_since_status |= flag

    def _run_control(self, d: c.Decoded) -> None:
        """A RunControl frame, by the rules of the module's docstring."""
        command, run_id, period_us = (int(d.signals[k]) for k in ("Command", "RunId", "CyclePeriod"))
        starts = command in (c.RUN_COMMANDS["start"], c.RUN_COMMANDS["reset"])
        if self.run_active:
            if starts:
                name = "start" if command == c.RUN_COMMANDS["start"] else "reset"
                return self._refuse_run_control(f"{name}_mid_run", c.FAULT_FOREIGN)
            if self._run_known and run_id != self.run_id:  # met mid-stop, it never heard the run's id
                return self._refuse_run_control("other_run_id", c.FAULT_FOREIGN)
            if self._run_control_counter is not None:  # a node met mid-stop heard none of the run's
                delta = (d.counter - self._run_control_counter) % 16
                if delta == 0:
                    return self._refuse_run_control("repeated_counter", c.FAULT_COUNTER)
                if delta > c.STALE_DELTA:
                    return self._refuse_run_control("stale_counter", c.FAULT_COUNTER)
        low_us, high_us = CYCLE_PERIOD_US
        if starts and period_us and not low_us <= period_us <= high_us:
            return self._refuse_run_control("period_out_of_bounds", c.FAULT_RANGE)
        self._run_control_counter = d.counter
        if starts:
            self._law_failed = False
            if period_us and period_us / 1e6 != self.control_period_s:
                self._adopt_period(period_us / 1e6)
            try:
                self.controller.reset()
            except Exception as exc:  # the law's own code; this run goes unanswered
                self._law_raised("reset", exc)
            self.controller.estimator.run_start_seen = command == c.RUN_COMMANDS["start"]
            self.assembler.reset()
            self.codec.resync()
            self.run_id, self._run_known = run_id, True
            self._cadence, self._cycle_end, self._period_refused = [], None, False
            # equivalent mutant: None for False (_served_in_run is only ever tested for truth)
            self._served_in_run = False  # pragma: no mutate
            # equivalent mutant: None for False (_demand_stale is only ever tested for truth)
            self._demand_stale = False  # pragma: no mutate
            if command == c.RUN_COMMANDS["start"]:
                self.runs_started += 1
                self.in_run = True
                self._end_operation_cycle()
                self.dtc_monitor.start(self.findings())
                # sensor cycles are due from now: the watchdog runs, the lamp stays off meanwhile
                self._last_sensor, self._last_sensor_rx, self._timed_out = time.monotonic(), 0.0, False
        elif command == c.RUN_COMMANDS["stop"]:
            self._end_operation_cycle()
            # equivalent mutant: None for False (in_run is only ever tested for truth)
            self.in_run = self._served_in_run = False  # pragma: no mutate
            self.state = "passive"  # the run is over: idle, not a fault
            self.assembler.reset()
            gc.collect()  # between runs: the only time a GC pause cannot cost a cycle

    def _adopt_period(self, period_s: float) -> None:
        """Run at the plant's cycle: the control law (its observer's discretisation), the
        sensor assembler and the watchdog all take the period."""
        self.control_period_s = self.step_timing.period_s = period_s
        config = dataclasses.replace(self.cfg.controller, control_period_s=period_s)
        try:
            self.controller = make_controller(self.cfg.algo, config, self.cfg.output)
        except ControllerError as exc:  # the law's own constructor: this run goes unanswered
            self._law_raised("__init__", exc.__cause__ or exc)
        self.assembler = c.SensorAssembler(period_s, self.cfg.hold_cycles, self.cfg.controller.truth_inputs)
        self._sync_timing()

    def _sync_timing(self) -> None:
        """Time checks as the plant's mode allows: a realtime plant's frames come a period apart
        on the wall clock, so their timestamps judge staleness (the codec's resynchronisation
        after a silence past the counter's span, the assembler's held frames and clock); a
        lockstep plant's cadence is the loop's, not the period's, so there the counters do."""
        realtime = self.plant_mode == "realtime"
        self.assembler.timed = realtime
        self.codec.time_checked(self.control_period_s if realtime else None)

    def _judge_cadence(self, d: c.Decoded) -> None:
        """A realtime run's first ``CADENCE_CYCLES`` InertialSensor intervals (consecutive
        counters) against the period its RunControl stated: a median off by more than
        ``CADENCE_TOLERANCE`` refuses the run (passive, counted, the lamp on)."""
        last, self._cycle_end = self._cycle_end, (d.timestamp, d.counter)
        # equivalent mutant: > for >= (a 17th interval is taken, and never judged)
        judged = len(self._cadence) >= CADENCE_CYCLES  # pragma: no mutate
        if self.plant_mode != "realtime" or last is None or not (last[0] and d.timestamp) or judged:
            return
        if (d.counter - last[1]) % 16 != 1:  # a lost cycle between: no interval of one period
            return
        self._cadence.append(d.timestamp - last[0])
        if len(self._cadence) == CADENCE_CYCLES:
            # equivalent mutants: 1000001.0 for 1e6 (1 ppm of a period, below the stamps' microsecond)
            median_us = round(1e6 * sorted(self._cadence)[CADENCE_CYCLES // 2])  # pragma: no mutate
            # equivalent mutants: 1000001.0 for 1e6 (as above)
            period_us = round(1e6 * self.control_period_s)  # pragma: no mutate
            if abs(median_us - period_us) > CADENCE_TOLERANCE * period_us:
                self._period_refused = True
                self.state = "passive"
                self._refuse_run_control("period_mismatch", c.FAULT_RANGE)

    def _driver_demand_stale(self, at: float) -> bool:
        """True (and passive, counted, the lamp on) if the driver's last demand is older than
        ``driver_demand_stale_s`` at this cycle's arrival: the torque laws clamp to it, so a
        demand that stopped coming must not be braked on."""
        since = self.assembler.driver_demand_at
        stale = bool(at and since) and at - since > self.driver_demand_stale_s
        if stale:
            if not self._demand_stale:
                self.driver_demand_stale_episodes += 1
            self.driver_demand_stale_cycles += 1
            self.state = "passive"
        self._demand_stale = stale
        return stale

    def _go_passive(self, silence_s: float) -> None:
        self.detection_delays.add(silence_s)
        self.detection_own.add(max(silence_s - self._woke_late, 0.0))
        self.state = "passive"
        self._timed_out = True
        self.passive_episodes += 1

    def _law_raised(self, method: str, exc: Exception, t_s: float | None = None) -> None:
        """The law's ``method`` raised: counted, the first traceback printed once, the lamp lit
        and no command for the rest of the run (the plant falls back to base braking)."""
        if not self.user_code_errors:
            print(f"abs-hil controller: {failure(self.controller, method, exc, t_s)}", file=sys.stderr)
            traceback.print_exception(exc, file=sys.stderr)
        self.user_code_errors[method] += 1
        self._law_failed, self.state = True, "passive"

    def _send_status(self) -> None:
        flags = self._flags_since_status
        if (self._timed_out or self._demand_stale) and self.in_run:
            flags |= c.FAULT_SENSOR_TIMEOUT  # the sensor cycles, or the driver's demand, stopped
        estimate = self.controller.estimate
        handed_back = self.controller.supervisor.base_braking  # the supervisor gave the brakes to the driver
        if estimate is not None and estimate.wheel_faults:
            flags |= c.FAULT_WHEEL_SENSOR
        if estimate is not None and estimate.inertial_fault:
            flags |= c.FAULT_INERTIAL_SENSOR
        self._flags_since_status = 0
        self._lamp = 1 if flags or handed_back or self._law_failed else 0  # also the lamp DID's
        frame = self.codec.encode(
            "ControllerStatus",
            {
                "Algorithm": c.ALGORITHMS.get(self.cfg.algo, c.ALGORITHMS["plugin"]),  # a plug-in: no value of its own
                "ControllerState": c.CONTROLLER_STATES[
                    "fault"
                    if self.state == "active" and ((estimate is not None and estimate.abs_off) or handed_back)
                    else self.state
                ],
                "OutputMode": c.OUTPUT_MODES[self.cfg.output],
                "WarningLamp": self._lamp,
                "FaultFlags": flags,
                "RunId": self.run_id,
                "Rejections": min(self.codec.rejected, 65535),
                "CyclesLow": self.cycles % 4096,
            },
        )
        try:
            self.bus.send(frame)
            self.frames_sent += 1
        except can.CanError:
            self.send_errors += 1
        self._monitor_dtcs()
        if not self._cycles_due():  # in a run, only after a sensor cycle: never across one
            self._serve_diagnostics()
        estimating = self.cfg.send_estimates and self.state == "active" and self._estimate_counter is not None
        if estimating and self.controller.estimate is not None:
            self._send_estimate(self._estimate_counter, self.controller.estimate)

    # --- diagnostics: the DTC memory's operation cycles and the UDS server -------------------
    def findings(self) -> Findings:
        """What the service has found now, for the DTC monitor."""
        estimate = self.controller.estimate
        rejections = self.codec.rejections
        return Findings(
            wheel_kinds=self.controller.estimator.wheel_fault_kinds(),
            inertial_fault=bool(estimate is not None and estimate.inertial_fault),
            sensor_timeout=self._timed_out and self.in_run,
            driver_demand_stale=self._demand_stale,
            command_path_lost=bool(self.controller.actuator_bypassed) and self.in_run,
            law_failed=self._law_failed,
            cycles=self.cycles,
            crc_rejections=rejections[c.CRC],
            counter_rejections=rejections[c.REPEATED] + rejections[c.STALE],
            # with SecOC a replayed or forged RunControl is turned away by its authenticator
            run_control_rejected=self.run_control_rejected.total()
            + (self.verifier.rejections.total() if self.verifier is not None else 0),
            foreign_sender=self.faults_seen["foreign_sender"],
        )

    def _snapshot(self) -> dict[int, bytes]:
        values = self.data(self.uds.session)
        return {did: diag.DID_BY_NUMBER[did].encode(values[did]) for did in diag.SNAPSHOT_DIDS}

    def _monitor_dtcs(self) -> None:
        """Each status period: the faults found go to the DTC memory (a lapsed run ends its
        operation cycle)."""
        if not self.dtc_monitor.cycle_open:
            return
        if self._served_in_run and not self.run_active:
            self._end_operation_cycle()
        else:
            for code in self.dtc_monitor.observe(self.findings(), self._snapshot):
                self.dtc_changes.append((round(self.clock_s, 4), code))

    def _cycles_due(self) -> bool:
        """Sensor cycles are coming (a run, its sensors not timed out, its period not refused):
        diagnostic requests then wait for the slack after a cycle, one turn a ``TASK_PERIOD_S``."""
        return self.in_run and not self._timed_out and not self._period_refused

    def _serve_diagnostics(self) -> None:
        """The UDS server's turn: the ISO-TP frames received, the requests complete, their
        responses, the session's timeout and a routine's next step."""
        served, self._diag_pending = self._diag_pending, False
        began = time.perf_counter()
        now = time.monotonic()
        for request, functional in self.isotp.process():
            response = self.uds.handle(request, functional, now)
            if response is not None:
                self.isotp.respond(response)
        due = self.uds.poll(now)
        if due is not None:
            self.isotp.respond(due)
        if served:
            self.diag_time.add(time.perf_counter() - began)

    def _end_operation_cycle(self) -> None:
        for code in self.dtc_monitor.end(self.findings(), self._snapshot):
            self.dtc_changes.append((round(self.clock_s, 4), code))

    def _send_diag(self, frame: can.Message) -> None:
        self.bus.send(frame)  # a CanError is the endpoint's to count
        self.frames_sent += 1

    def run_in_progress(self) -> bool:
        return self.run_active

    def at_standstill(self) -> bool:
        """No run, and the last estimate (if any) at rest: the valve test may run."""
        estimate = self.controller.estimate
        return not self.run_active and (estimate is None or abs(estimate.v_ref) < 0.3)

    def data(self, session: int) -> dict[int, tuple[float, ...] | str]:
        """Every DID's physical value now (contract/diagnostics.py's table)."""
        estimate = self.controller.estimate
        v_kmh = 3.6 * estimate.v_ref if estimate is not None else 0.0
        omega = tuple(estimate.omega) if estimate is not None else (0.0,) * 4
        return {
            diag.VIN: self.cfg.vin,
            diag.SOFTWARE_NUMBER: f"abs-hil {self.cfg.algo}",
            diag.SOFTWARE_VERSION: __version__,
            diag.ACTIVE_SESSION: (session,),
            diag.VEHICLE_SPEED: (v_kmh,),
            diag.WHEEL_SPEEDS: omega,
            diag.TIME_INTO_STOP: (self.clock_s,),
            diag.CONTROLLER_STATE: (c.CONTROLLER_STATES[self.state],),
            diag.LAMP: (self._lamp,),
            diag.VALVE_MODES: self._last_valves,
            diag.CYCLE_TIME: (self.control_period_s * 1e6, self._last_step_s * 1e6),
            diag.REJECTED_FRAMES: (self.codec.rejected,),
        }

    def valve_test(self, wheel: int, mode: int | None) -> None:
        """RoutineControl's valve test: ``mode`` on ``wheel``, the others (and all, at the end)
        on apply: the driver's pressure passes."""
        modes = tuple(mode if i == wheel and mode is not None else 0 for i in range(4))
        try:
            self.bus.send(c.valve_command_frame(self.codec, 0, modes))
            self.frames_sent += 1
        except can.CanError:
            self.send_errors += 1
        self._last_valves = modes  # type: ignore[assignment]

    def reset(self, kind: int) -> None:
        """ECUReset between runs: the run's state from scratch; a hard reset also reads the DTC
        memory back from its file, as a power cycle would."""
        self.controller.reset()
        self.assembler.reset()
        self.codec.resync()
        self.state, self.in_run, self._served_in_run, self._law_failed = "passive", False, False, False
        if kind == diag.RESETS["hard"] and self.cfg.dtc_file:
            self.dtc_memory.flush()
            self.dtc_memory = self.uds.memory = DtcMemory(Path(self.cfg.dtc_file))
            self.dtc_monitor = DtcMonitor(self.dtc_memory, monitored=not self.cfg.controller.truth_inputs)

    def diagnostics_summary(self) -> dict:
        """The DTCs set (status other than after a clear), their changes and the UDS server's counts."""
        return {
            "dtcs": {
                diag.dtc_code(n): r.status
                for n, r in self.dtc_memory.records.items()
                if r.status != diag.STATUS_AFTER_CLEAR
            },
            "dtc_changes": [list(x) for x in self.dtc_changes],
            "dtc_file": self.cfg.dtc_file,
            "dtc_file_writes": self.dtc_memory.writes,
            "uds": self.uds.summary() | {"service_time": self.diag_time.summary_us()},
        }

    def summary(self) -> dict:
        """What the service did: cycles, rejections by cause, latency (sensor rx -> command tx)."""
        return {
            "node": "controller",
            "algo": self.cfg.algo,
            "output": self.cfg.output,
            "gains": gains_for(self.cfg.algo, list(self.cfg.controller.gains)),
            "params": params_of(self.controller),
            "inputs": "truth inputs" if self.cfg.controller.truth_inputs else "estimated",
            "sensor_monitoring": self.controller.estimator.diagnostics(),
            "supervisor": self.controller.supervisor.summary(),
            "user_code_errors": dict(sorted(self.user_code_errors.items())),
            "commands_refused": dict(sorted(self.commands_refused.items())),
            "control_period_s": self.control_period_s,
            "cycles": self.cycles,
            "commands_sent": self.commands_sent,
            "runs_started": self.runs_started,
            "state": self.state,
            "watchdog_s": self.watchdog_s,
            "passive_episodes": self.passive_episodes,
            "watchdog_detection": self.detection_delays.summary_us((50.0,)),
            "watchdog_detection_own": self.detection_own.summary_us((50.0,)),
            "run_control_rejected": {cause: self.run_control_rejected[cause] for cause in RUN_CONTROL_CAUSES},
            "driver_demand": {
                "stale_after_s": self.driver_demand_stale_s,
                "stale_episodes": self.driver_demand_stale_episodes,
                "unanswered_cycles": self.driver_demand_stale_cycles,
            },
            "resynchronised_after_silence": {"frames": self.codec.resynced, "cycles": self.assembler.resynced},
            "too_old_to_answer": self.too_old_to_answer,
            "secoc": self.verifier.summary() if self.verifier is not None else None,
            "clock_s": round(self.clock_s, 6),
            "incomplete_cycles": self.assembler.incomplete,
            "held_frames": self.assembler.held,
            "rejections": {cause: self.codec.rejections.get(cause, 0) for cause in c.REJECTION_CAUSES},
            "rejected_total": self.codec.rejected,
            "frames_lost_by_counter": self.codec.lost,
            "foreign_frames": self.codec.foreign,
            "foreign_sender_on_command_ids": self.faults_seen["foreign_sender"],
            "send_errors": self.send_errors,
            "frames_sent": self.frames_sent,
            "receive_drops": self.receive_drops,
            "receives": self.receives(),
            "latency": self.latency.summary_us(),
            "step_time": self.step_timing.summary(),
            "diagnostics": self.diagnostics_summary(),
        }

    def receives(self) -> dict[str, int]:
        """The contract's messages its bus's receive filters let through, with their IDs, by
        the bus's own rule (python-can's, the one its software filtering applies)."""
        return {
            m.name: m.frame_id
            for m in self.codec.db.messages
            if self.bus._matches_filters(can.Message(arbitration_id=m.frame_id, is_extended_id=m.is_extended_frame))
        }
