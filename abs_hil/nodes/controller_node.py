"""The ABS controller as a long-running CAN service.

It runs the same controller code as the offline loop on each complete sensor cycle and
sends the command at once; sends its status frame at its own cycle; goes passive (stops
commanding, flags the fault) after ``watchdog_cycles`` control periods without a valid
sensor cycle and active again when they return; resets for each run on RunControl
start; and never acts on a rejected frame.
"""

from __future__ import annotations

import dataclasses
import gc
import math
import os
import threading
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field

import can

from abs_hil.contract import codec as c
from abs_hil.contract.messages import VehicleEstimate
from abs_hil.controllers import Controller, ControllerConfig, gains_for, make_controller
from abs_hil.nodes.bus import OTHER_CLOCK_S, receive_drops
from abs_hil.nodes.realtime import no_gc_pauses
from abs_hil.nodes.stats import Histogram

#: In lockstep a cycle has no fixed wall-clock length: the watchdog counts cycles of this length.
LOCKSTEP_WATCHDOG_PERIOD_S = 0.05

#: The longest single wait for a frame: ``stop`` is looked at least this often.
BUS_WAIT_S = 0.05

#: How many of its own recent command payloads the controller remembers.
OWN_PAYLOADS = 512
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

    @property
    def spin_s(self) -> float:
        return self.spin_us * 1e-6


def controller_listens(cfg: ServiceConfig) -> tuple[str, ...]:
    """The messages the service takes (its bus's receive filters): ``LISTEN``, less the
    bench's truth frames unless it runs on truth inputs. An ECU never wakes for them."""
    return tuple(name for name in LISTEN if cfg.controller.truth_inputs or name not in c.TRUTH_MESSAGES)


class ControllerService:
    """One controller node on one bus; ``serve`` until ``stop`` is set."""

    def __init__(self, bus: can.BusABC, cfg: ServiceConfig, codec: c.Codec | None = None) -> None:
        self.bus = bus
        self.cfg = cfg
        self.codec = codec or c.Codec(cfg.dbc)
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
        if frame.arbitration_id in self._own_command_ids:
            if bytes(frame.data) in self._sent_payloads:
                return  # our own frame looped back (udp_multicast)
            self.faults_seen["foreign_sender"] += 1
            self._flags_since_status |= c.FAULT_FOREIGN
            return
        before = self.codec.rejected
        d = self.codec.decode(frame)
        if d is None:
            if self.codec.rejected > before:
                self._flags_since_status |= c.FAULT_BY_CAUSE[self.codec.last_rejection]
            return
        if d.name == "RunControl":
            self._run_control(int(d.signals["Command"]), int(d.signals["RunId"]), int(d.signals["CyclePeriod"]))
            return
        if d.name == "PlantStatus":
            self.plant_mode = "lockstep" if int(d.signals["PlantMode"]) == c.PLANT_MODES["lockstep"] else "realtime"
            # the plant's modulator in its failsafe: our commands do not brake, the driver does
            self.controller.actuator_bypassed = int(d.signals["PlantState"]) == c.PLANT_STATES["base_braking"]
            return
        complete = self.assembler.feed(d)
        if complete is None:
            return
        measurement, sensor_counter, rx_timestamp = complete
        self._last_sensor = time.monotonic()
        self._last_sensor_rx = frame.timestamp
        queued = time.time() - frame.timestamp  # how long it waited for us (the bus's timestamp)
        # equivalent mutants: <= for < (a wait of exactly 0 subtracts nothing; one of exactly
        # OTHER_CLOCK_S, to the bit, is no real stamp); with them 1.0 for 0.0 is not made
        on_this_clock = 0.0 < queued < OTHER_CLOCK_S  # pragma: no mutate
        self._last_arrival = self._last_sensor - (queued if on_this_clock else 0.0)
        self.state, self.in_run = "active", True
        # equivalent mutant: None for False (_timed_out is only ever tested for truth)
        self._timed_out = False  # pragma: no mutate
        command = self.controller.step(measurement)
        if self.cfg.output == "valve":
            out = c.valve_command_frame(self.codec, sensor_counter, command.valve_modes)
        else:
            out = c.torque_command_frame(self.codec, sensor_counter, command)
        try:
            self.bus.send(out)
        except can.CanError:
            self.send_errors += 1
            return
        payload = bytes(out.data)
        self._sent_payloads.pop(payload, None)  # re-sent bytes move to the newest end
        # equivalent mutant: "" for None (an ordered set: the values are never read)
        self._sent_payloads[payload] = None  # pragma: no mutate
        if len(self._sent_payloads) > OWN_PAYLOADS:
            del self._sent_payloads[next(iter(self._sent_payloads))]
        self.frames_sent += 1
        self.cycles += 1
        self.commands_sent += 1
        if rx_timestamp:
            self.latency.add(time.time() - rx_timestamp)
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

    def _run_control(self, command: int, run_id: int, period_us: int) -> None:
        if command in (c.RUN_COMMANDS["start"], c.RUN_COMMANDS["reset"]):
            if period_us and period_us / 1e6 != self.control_period_s:
                self._adopt_period(period_us / 1e6)
            self.controller.reset()
            self.controller.estimator.run_start_seen = command == c.RUN_COMMANDS["start"]
            self.assembler.reset()
            self.codec.resync()
            self.run_id = run_id
            if command == c.RUN_COMMANDS["start"]:
                self.runs_started += 1
                self.in_run = True
                # sensor cycles are due from now: the watchdog runs, the lamp stays off meanwhile
                self._last_sensor, self._last_sensor_rx, self._timed_out = time.monotonic(), 0.0, False
        elif command == c.RUN_COMMANDS["stop"]:
            # equivalent mutant: None for False (in_run is only ever tested for truth)
            self.in_run = False  # pragma: no mutate
            self.state = "passive"  # the run is over: idle, not a fault
            self.assembler.reset()
            gc.collect()  # between runs: the only time a GC pause cannot cost a cycle

    def _adopt_period(self, period_s: float) -> None:
        """Run at the plant's cycle: the control law (its observer's discretisation), the
        sensor assembler and the watchdog all take the period."""
        self.control_period_s = period_s
        config = dataclasses.replace(self.cfg.controller, control_period_s=period_s)
        self.controller = make_controller(self.cfg.algo, config, self.cfg.output)
        self.assembler = c.SensorAssembler(period_s, self.cfg.hold_cycles, self.cfg.controller.truth_inputs)

    def _go_passive(self, silence_s: float) -> None:
        self.detection_delays.add(silence_s)
        self.detection_own.add(max(silence_s - self._woke_late, 0.0))
        self.state = "passive"
        self._timed_out = True
        self.passive_episodes += 1

    def _send_status(self) -> None:
        flags = self._flags_since_status
        if self._timed_out and self.in_run:
            flags |= c.FAULT_SENSOR_TIMEOUT
        estimate = self.controller.estimate
        handed_back = self.controller.supervisor.base_braking  # the supervisor gave the brakes to the driver
        if estimate is not None and estimate.wheel_faults:
            flags |= c.FAULT_WHEEL_SENSOR
        if estimate is not None and estimate.inertial_fault:
            flags |= c.FAULT_INERTIAL_SENSOR
        self._flags_since_status = 0
        frame = self.codec.encode(
            "ControllerStatus",
            {
                "Algorithm": c.ALGORITHMS[self.cfg.algo],
                "ControllerState": c.CONTROLLER_STATES[
                    "fault"
                    if self.state == "active" and ((estimate is not None and estimate.abs_off) or handed_back)
                    else self.state
                ],
                "OutputMode": c.OUTPUT_MODES[self.cfg.output],
                "WarningLamp": 1 if flags or handed_back else 0,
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
        estimating = self.cfg.send_estimates and self.state == "active" and self._estimate_counter is not None
        if estimating and self.controller.estimate is not None:
            self._send_estimate(self._estimate_counter, self.controller.estimate)

    def summary(self) -> dict:
        """What the service did: cycles, rejections by cause, latency (sensor rx -> command tx)."""
        return {
            "node": "controller",
            "algo": self.cfg.algo,
            "output": self.cfg.output,
            "gains": gains_for(self.cfg.algo, list(self.cfg.controller.gains)),
            "inputs": "truth inputs" if self.cfg.controller.truth_inputs else "estimated",
            "sensor_monitoring": self.controller.estimator.diagnostics(),
            "supervisor": self.controller.supervisor.summary(),
            "control_period_s": self.control_period_s,
            "cycles": self.cycles,
            "commands_sent": self.commands_sent,
            "runs_started": self.runs_started,
            "state": self.state,
            "watchdog_s": self.watchdog_s,
            "passive_episodes": self.passive_episodes,
            "watchdog_detection": self.detection_delays.summary_us((50.0,)),
            "watchdog_detection_own": self.detection_own.summary_us((50.0,)),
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
        }

    def receives(self) -> dict[str, int]:
        """The contract's messages its bus's receive filters let through, with their IDs, by
        the bus's own rule (python-can's, the one its software filtering applies)."""
        return {
            m.name: m.frame_id
            for m in self.codec.db.messages
            if self.bus._matches_filters(can.Message(arbitration_id=m.frame_id, is_extended_id=m.is_extended_frame))
        }
