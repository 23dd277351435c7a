"""The transport's own limit: a minimal python-can echo with a control cycle's frame pattern.

The echo plant publishes one sensor cycle's frames (the plant node's, encoded once through
the contract: same IDs, same sizes, InertialSensor last), then takes frames until the next
deadline as the plant node does (polling until the answer, sleeping, then spinning for the
last stretch). The echo controller answers each InertialSensor with one command frame that
carries the cycle's alive counter, and does nothing else: no decoding, no E2E check, no
control law. Both measure what the nodes measure (the controller: from the bus's receive
timestamp to the sent answer; the plant: cycles without an answer to that cycle in time),
so that the real loop's figures can be given as ratios to these, measured side by side.
"""

from __future__ import annotations

import os
import threading
import time
from dataclasses import dataclass

import can

from abs_hil.contract import codec as c
from abs_hil.contract.messages import Truth
from abs_hil.nodes.plant_node import LATE_S, SPIN_S
from abs_hil.nodes.stats import Histogram

#: The echo controller gives up after this long without a sensor frame [s].
IDLE_S = 2.0


@dataclass(frozen=True)
class EchoConfig:
    """The echo's timing: the plant node's defaults."""

    rate_hz: float = 1000.0
    seconds: float = 10.0
    spin_s: float = 0.0  # poll, not sleep, this long after publishing (the plant node's --spin)
    command_deadline: float = 0.8  # an answer must arrive within this part of the cycle
    lockstep: bool = False  # publish the next cycle as soon as the answer is in: no clock
    lockstep_timeout_s: float = 1.0  # lockstep: wait this long for an answer (the plant node's)


def cycle_frames(codec: c.Codec) -> tuple[list[can.Message], can.Message]:
    """One sensor cycle's frames as the plant sends them, and a command frame as the
    controller answers (torque output), encoded once."""
    omega = (80.0,) * 4
    truth = Truth(25.0, -8.0, (3900.0, 3900.0, 1500.0, 1500.0))
    frames = c.sensor_frames(codec, 0, omega, (-8.0, 0.0), 0.0, truth)
    command = codec.encode("BrakeTorqueCommand", dict.fromkeys(c.BRAKE_TORQUES, 1000) | {"SensorCounter": 0})
    return frames, command


def run_echo_plant(bus: can.BusABC, codec: c.Codec, cfg: EchoConfig, stop: threading.Event) -> dict:
    """Publish the sensor pattern at ``rate_hz`` for ``seconds``; count the cycles whose
    answer (same counter, command ID) did not arrive within the command deadline. In
    lockstep, each cycle follows the last one's answer at once."""
    if cfg.lockstep:
        return _lockstep_plant(bus, codec, cfg, stop)
    frames, command = cycle_frames(codec)
    answer_id = command.arbitration_id
    period = 1.0 / cfg.rate_hz
    final_spin = SPIN_S if cfg.spin_s > 0.0 else 0.0
    lateness = Histogram()
    cycles = missing = late_steps = 0
    deadline = time.perf_counter() + period
    for cycle in range(round(cfg.seconds * cfg.rate_hz)):
        if stop.is_set():
            break
        counter = cycle & 0xFF
        frames[-1].data[7] = counter  # the alive byte the answer must carry back
        published = time.perf_counter()
        for frame in frames:
            bus.send(frame)
        answered, poll_until = False, published + cfg.spin_s
        answer_by = published + cfg.command_deadline * period
        while not stop.is_set():
            now = time.perf_counter()
            remaining = deadline - now
            if remaining <= 0.0:
                break
            polling = remaining <= final_spin or (now < poll_until and not answered)
            msg = bus.recv(timeout=0.0 if polling else remaining - final_spin)
            if msg is not None:
                if msg.arbitration_id == answer_id and msg.data[7] == counter and time.perf_counter() <= answer_by:
                    answered = True
            elif polling:
                os.sched_yield()
        late = time.perf_counter() - deadline
        lateness.add(late)
        late_steps += late > LATE_S
        deadline = deadline + period if late < period else time.perf_counter() + period
        cycles += 1
        missing += not answered
    return {
        "cycles": cycles,
        "missing_commands": missing,
        "missed_pct": round(100.0 * missing / max(cycles, 1), 3),
        "late_steps": late_steps,
        "lateness": lateness.summary_us(),
    }


def _lockstep_plant(bus: can.BusABC, codec: c.Codec, cfg: EchoConfig, stop: threading.Event) -> dict:
    """The transport's lockstep ceiling: cycles exchanged as fast as the answers come,
    waiting for each as the plant node does (polling for ``spin_s``, then sleeping)."""
    frames, command = cycle_frames(codec)
    answer_id = command.arbitration_id
    cycles = missing = 0
    start = time.perf_counter()
    for cycle in range(round(cfg.seconds * cfg.rate_hz)):
        if stop.is_set():
            break
        counter = cycle & 0xFF
        frames[-1].data[7] = counter
        for frame in frames:
            bus.send(frame)
        now = time.perf_counter()
        give_up, poll_until = now + cfg.lockstep_timeout_s, now + cfg.spin_s
        while (remaining := give_up - (now := time.perf_counter())) > 0.0 and not stop.is_set():
            msg = bus.recv(timeout=0.0 if now < poll_until else remaining)
            if msg is not None and msg.arbitration_id == answer_id and msg.data[7] == counter:
                break
            if msg is None and now < poll_until:
                os.sched_yield()
        else:
            missing += 1
        cycles += 1
    wall = time.perf_counter() - start
    return {
        "cycles": cycles,
        "missing_commands": missing,
        "wall_s": round(wall, 4),
        "x_real_time": round(cycles / cfg.rate_hz / wall, 2),
    }


class EchoController:
    """Answers every InertialSensor with one command frame carrying its alive byte."""

    def __init__(self, bus: can.BusABC, codec: c.Codec) -> None:
        self.bus = bus
        frames, self._command = cycle_frames(codec)
        self._last_id = frames[-1].arbitration_id
        self.latency = Histogram()
        self.answered = 0
        self.last_seen: float | None = None

    def take(self, msg: can.Message) -> bool:
        """Answer it if it ends a cycle; whether it did."""
        if msg.arbitration_id != self._last_id:
            return False
        self.last_seen = time.monotonic()
        self._command.data[7] = msg.data[7]
        self.bus.send(self._command)
        self.latency.add(time.time() - msg.timestamp)
        self.answered += 1
        return True

    def poll(self) -> None:
        """Answer what is queued now, without waiting (the plant's turn-giving in lockstep)."""
        while (msg := self.bus.recv(timeout=0.0)) is not None:
            self.take(msg)

    def summary(self) -> dict:
        return {"answered": self.answered, "latency": self.latency.summary_us()}


def run_echo_controller(
    bus: can.BusABC, codec: c.Codec, stop: threading.Event, idle_s: float = IDLE_S, poll_after_s: float = 0.0
) -> dict:
    """Answer every InertialSensor until ``stop`` or ``idle_s`` without a sensor frame (after
    the first). With ``poll_after_s`` it polls for that long after each answer, as the
    controller node does for a lockstep plant (whose next cycle follows at once)."""
    echo = EchoController(bus, codec)
    poll_until = 0.0
    while not stop.is_set():
        polling = time.perf_counter() < poll_until
        msg = bus.recv(timeout=0.0 if polling else 0.05)
        if msg is not None:
            if echo.take(msg) and poll_after_s > 0.0:
                poll_until = time.perf_counter() + poll_after_s
        elif polling:
            os.sched_yield()
        elif echo.last_seen is not None and time.monotonic() - echo.last_seen > idle_s:
            break
    return echo.summary()
