"""A fault-injecting gateway between two buses: every frame from one side is forwarded to
the other, and on the way it may be dropped (at random, or all of them during a burst),
delayed with jitter, duplicated, reordered with the next frame, or have one bit flipped.

The fault model is plain and seeded (:class:`FaultModel`), so a campaign is repeatable;
the gateway around it is two receive threads and one scheduled sender.
"""

from __future__ import annotations

import heapq
import itertools
import random
import threading
import time
from collections import Counter, deque
from dataclasses import dataclass

import can

from abs_hil.nodes.stats import Histogram


@dataclass(frozen=True)
class FaultSpec:
    """What happens to frames in one direction. Probabilities are per frame."""

    drop: float = 0.0
    burst_s: float = 0.0  # drop every frame for this long ...
    burst_at_s: float = 1.0  # ... starting this long after the first frame from side a
    delay_s: float = 0.0
    jitter_s: float = 0.0  # extra delay, uniform in [0, jitter_s]; frames keep their order
    duplicate: float = 0.0
    reorder: float = 0.0  # swap the frame with the next one in the same direction
    corrupt: float = 0.0  # flip one random bit of the payload
    seed: int = 0
    only_ids: frozenset[int] = frozenset()  # faults for these IDs only, the rest forwarded clean (empty: all)

    def check(self) -> None:
        for name in ("drop", "duplicate", "reorder", "corrupt"):
            p = getattr(self, name)
            if not 0.0 <= p <= 1.0:
                raise ValueError(f"--{name} is a probability in [0, 1], not {p:g}")
        for name in ("burst_s", "burst_at_s", "delay_s", "jitter_s"):
            if getattr(self, name) < 0.0:
                raise ValueError(f"--{name.removesuffix('_s').replace('_', '-')} must not be negative")


class FaultModel:
    """Decides, frame by frame, what the gateway sends and when (seconds after receipt)."""

    def __init__(self, spec: FaultSpec) -> None:
        spec.check()
        self.spec = spec
        self.rng = random.Random(spec.seed)
        self.counts: Counter[str] = Counter()
        self.corrupted_ids: Counter[int] = Counter()  # which frames had a bit flipped
        self._held: can.Message | None = None
        self._last_due = 0.0

    def plan(self, frame: can.Message, t: float) -> list[tuple[float, can.Message]]:
        """The (delay, frame) pairs to send for a frame received ``t`` s after the traffic began
        (negative before it)."""
        s, rng = self.spec, self.rng
        self.counts["received"] += 1
        if s.only_ids and frame.arbitration_id not in s.only_ids:
            return [(0.0, frame)]
        if s.burst_s and s.burst_at_s <= t < s.burst_at_s + s.burst_s:
            self.counts["dropped_burst"] += 1
            return []
        if s.drop and rng.random() < s.drop:
            self.counts["dropped"] += 1
            return []
        if s.corrupt and rng.random() < s.corrupt and len(frame.data):
            data = bytearray(frame.data)
            bit = rng.randrange(8 * len(data))
            data[bit // 8] ^= 1 << (bit % 8)
            frame = _copy(frame, bytes(data))
            self.counts["corrupted"] += 1
            self.corrupted_ids[frame.arbitration_id] += 1
        out = [frame]
        if s.duplicate and rng.random() < s.duplicate:
            out.append(_copy(frame, bytes(frame.data)))
            self.counts["duplicated"] += 1
        if self._held is not None:  # the frame held back for reordering goes after this one
            out.append(self._held)
            self._held = None
        elif s.reorder and rng.random() < s.reorder:
            self._held = out.pop(0)
            self.counts["reordered"] += 1
        delay = s.delay_s + (rng.uniform(0.0, s.jitter_s) if s.jitter_s else 0.0)
        if s.delay_s or s.jitter_s:
            self.counts["delayed"] += len(out)
            # a gateway's queue is first in, first out: jitter varies the latency, it does
            # not reorder (reordering is its own fault)
            delay = max(t + delay, self._last_due) - t
            self._last_due = t + delay
        return [(delay, f) for f in out]

    def release_held(self) -> list[tuple[float, can.Message]]:
        """A frame still held for reordering when the traffic stops is sent after all."""
        held, self._held = self._held, None
        return [(self.spec.delay_s, held)] if held is not None else []


def _copy(frame: can.Message, data: bytes) -> can.Message:
    return can.Message(
        arbitration_id=frame.arbitration_id,
        data=data,
        is_extended_id=frame.is_extended_id,
        dlc=len(data),
        is_fd=frame.is_fd,
    )


class Gateway:
    """Forwards frames between bus A and bus B through one FaultModel per direction."""

    def __init__(self, bus_a: can.BusABC, bus_b: can.BusABC, a_to_b: FaultSpec, b_to_a: FaultSpec) -> None:
        self.buses = {"a": bus_a, "b": bus_b}
        self.models = {"a": FaultModel(a_to_b), "b": FaultModel(b_to_a)}  # keyed by the receiving side
        self._queue: list[tuple[float, int, str, can.Message]] = []
        self._seq = itertools.count()
        self._cv = threading.Condition()
        self._sent: dict[str, deque[tuple[int, bytes]]] = {"a": deque(maxlen=512), "b": deque(maxlen=512)}
        self.forwarded: Counter[str] = Counter()
        self.send_errors = 0
        self.lateness = Histogram(limit_s=0.5)
        self._start: float | None = None  # the first frame from side a: the traffic's start

    def run(self, stop: threading.Event) -> None:
        receivers = [threading.Thread(target=self._receive, args=(side, stop), daemon=True) for side in ("a", "b")]
        for thread in receivers:
            thread.start()
        self._send_loop(stop)
        for thread in receivers:
            thread.join(1.0)

    def _receive(self, side: str, stop: threading.Event) -> None:
        bus, other, model = self.buses[side], "b" if side == "a" else "a", self.models[side]
        while not stop.is_set():
            frame = bus.recv(timeout=0.05)
            if frame is None:
                with self._cv:
                    self._schedule(model.release_held(), other, time.perf_counter())
                continue
            key = (frame.arbitration_id, bytes(frame.data))
            if key in self._sent[side]:
                continue  # our own frame looped back (udp_multicast)
            now = time.perf_counter()
            if self._start is None and side == "a":
                self._start = now  # fault timing (the burst) counts from here, not from our own start
            t = now - self._start if self._start is not None else -1.0
            with self._cv:
                self._schedule(model.plan(frame, t), other, now)

    def _schedule(self, plan: list[tuple[float, can.Message]], to: str, now: float) -> None:
        for delay, frame in plan:
            heapq.heappush(self._queue, (now + delay, next(self._seq), to, frame))
        if plan:
            self._cv.notify()

    def _send_loop(self, stop: threading.Event) -> None:
        while not stop.is_set() or self._queue:
            with self._cv:
                if not self._queue:
                    self._cv.wait(timeout=0.05)
                    continue
                due, _, to, frame = self._queue[0]
                wait = due - time.perf_counter()
                if wait > 0.0:
                    self._cv.wait(timeout=min(wait, 0.05))
                    continue
                heapq.heappop(self._queue)
            self.lateness.add(time.perf_counter() - due)
            self._sent[to].append((frame.arbitration_id, bytes(frame.data)))
            try:
                self.buses[to].send(frame)
                self.forwarded[to] += 1
            except can.CanError:
                self.send_errors += 1
            if stop.is_set() and not self._queue:
                break

    def summary(self) -> dict:
        return {
            "a_to_b": {**dict(self.models["a"].counts), "sent": self.forwarded["b"]},
            "b_to_a": {**dict(self.models["b"].counts), "sent": self.forwarded["a"]},
            "corrupted_ids": {
                direction: {f"0x{frame_id:03X}": n for frame_id, n in sorted(self.models[side].corrupted_ids.items())}
                for direction, side in (("a_to_b", "a"), ("b_to_a", "b"))
            },
            "send_errors": self.send_errors,
            "schedule_lateness": self.lateness.summary_us(),
        }
