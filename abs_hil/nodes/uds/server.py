"""The UDS server: the session and its S3 timeout, dispatch to the services, negative
responses as ISO 14229-1 defines them, and the valve test's progress. It never raises on a
request: whatever a tester sends gets a response, a negative one, or (functionally addressed,
or with the suppress bit) none."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

from abs_hil.contract import diagnostics as d
from abs_hil.core.hydraulics import APPLY, DUMP, HOLD
from abs_hil.nodes.dtc import DtcMemory
from abs_hil.nodes.uds.services import DEFAULT, SERVICES, SUPPRESS, Refused

#: Negative responses a functionally addressed request does not get (ISO 14229-1 7.5).
SILENT_WHEN_FUNCTIONAL = frozenset((0x11, 0x12, 0x31, 0x7E, 0x7F))
#: The valve test: each step's modes for the tested wheel, and how long it lasts [s].
VALVE_STEPS = (DUMP, HOLD, APPLY)
VALVE_STEP_S = 0.2
COMPLETED, RUNNING, STOPPED = 0, 1, 2
#: During a run the server takes a turn at most this often [s], after a sensor cycle: an
#: ECU's diagnostic task. A tester flooding requests then costs the loop at most one turn in
#: ten 1 kHz cycles, and an exchange of two turns (a response in consecutive frames) still
#: begins well within P2 (50 ms).
TASK_PERIOD_S = 0.01


class Ecu(Protocol):
    """What the server needs of the controller it runs in."""

    def run_in_progress(self) -> bool: ...

    def at_standstill(self) -> bool: ...

    def data(self, session: int) -> dict[int, tuple[float, ...] | str]: ...

    def valve_test(self, wheel: int, mode: int | None) -> None: ...

    def reset(self, kind: int) -> None: ...


@dataclass
class ValveTest:
    """RoutineControl 0x0201's state: which wheel, since when, how it ended."""

    wheel: int | None = None
    started_s: float = 0.0
    step: int = -1
    status: int = COMPLETED
    answered: bool = True  # its final response sent

    @property
    def running(self) -> bool:
        return self.status == RUNNING

    def start(self, wheel: int, now_s: float) -> None:
        self.wheel, self.started_s, self.step, self.status, self.answered = wheel, now_s, -1, RUNNING, False

    def stop(self) -> None:
        self.status = STOPPED


@dataclass
class UdsServer:
    """One ECU's UDS server over its DTC memory; ``now`` is the service's monotonic clock [s]."""

    ecu: Ecu
    memory: DtcMemory
    session: int = DEFAULT
    now: float = 0.0
    last_request_s: float = 0.0
    reset_pending: int | None = None
    valve_test: ValveTest = field(default_factory=ValveTest)
    requests: int = 0
    requests_in_run: int = 0  # of them, while a run was in progress (served by the task period)
    negative: dict[int, int] = field(default_factory=dict)  # by NRC
    session_timeouts: int = 0

    def handle(self, request: bytes, functional: bool, now_s: float) -> bytes | None:
        """The response to one request (None: none is sent)."""
        self._expire_session(now_s)  # S3 ran out before this request came: it finds the default session
        self.now, self.last_request_s = now_s, now_s
        self.requests += 1
        self.requests_in_run += self.ecu.run_in_progress()
        if not request:
            return None
        sid = request[0]
        try:
            response = self._answer(request)
        except Refused as refused:
            self.negative[refused.nrc] = self.negative.get(refused.nrc, 0) + 1
            if functional and refused.nrc in SILENT_WHEN_FUNCTIONAL:
                return None
            return bytes((0x7F, sid, refused.nrc))
        service = SERVICES[sid]
        if service.sub_functions is not None and request[1] & SUPPRESS:
            return None
        return response

    def _answer(self, request: bytes) -> bytes:
        service = SERVICES.get(request[0])
        if service is None:
            raise Refused(0x11)
        if service.sub_functions is not None:
            if len(request) < 2:
                raise Refused(0x13)
            if request[1] & 0x7F not in service.sub_functions:
                raise Refused(0x12)
        if self.session not in service.sessions:
            raise Refused(0x7F)
        return service.answer(request, self)

    def poll(self, now_s: float) -> bytes | None:
        """Between cycles: the session's S3 timeout, a reset asked for, the valve test's next
        step; the response that is due now (the valve test's, once it has run), if any."""
        self.now = now_s
        self._expire_session(now_s)
        if self.reset_pending is not None:
            kind, self.reset_pending = self.reset_pending, None
            self.session = DEFAULT
            self.ecu.reset(kind)
        return self._valve_step(now_s)

    def _expire_session(self, now_s: float) -> None:
        """S3: a non-default session without a request for ``S3_S`` falls back to the default."""
        if self.session != DEFAULT and now_s - self.last_request_s > d.S3_S:
            self.session = DEFAULT
            self.session_timeouts += 1
            if self.valve_test.running:  # the routine needs the extended session
                self.valve_test.stop()

    def _valve_step(self, now_s: float) -> bytes | None:
        test = self.valve_test
        if test.wheel is None or test.answered:
            return None
        if test.running:
            step = int((now_s - test.started_s) / VALVE_STEP_S)
            if step < len(VALVE_STEPS):
                if step != test.step:
                    test.step = step
                    self.ecu.valve_test(test.wheel, VALVE_STEPS[step])
                return None
            test.status = COMPLETED
        self.ecu.valve_test(test.wheel, None)  # over: the valves back to the driver's
        test.answered = True
        return bytes((0x71, 0x01)) + d.VALVE_TEST_ROUTINE.to_bytes(2, "big") + bytes((test.status,))

    def summary(self) -> dict:
        return {
            "requests": self.requests,
            "requests_in_run": self.requests_in_run,
            "negative_responses": {d.NRC.get(k, hex(k)): v for k, v in sorted(self.negative.items())},
            "session": next(k for k, v in d.SESSIONS.items() if v == self.session),
            "session_timeouts": self.session_timeouts,
        }
