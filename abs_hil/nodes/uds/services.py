"""The UDS services the ABS controller answers, each a small class (as udsoncan's client has
one per service): its service ID, the sessions it is served in, and ``answer`` from the
request's bytes to the response's. A malformed or impossible request raises ``Refused`` with
its negative response code; nothing else reaches the server."""

from __future__ import annotations

import struct
from typing import TYPE_CHECKING, ClassVar

from abs_hil.contract import diagnostics as d

if TYPE_CHECKING:
    from abs_hil.nodes.uds.server import UdsServer

DEFAULT, EXTENDED = d.SESSIONS["default"], d.SESSIONS["extended"]
SUPPRESS = 0x80  # suppressPosRspMsgIndicationBit of a sub-function byte


class Refused(Exception):
    """The request is answered with this negative response code (ISO 14229-1 Annex A)."""

    def __init__(self, nrc: int) -> None:
        super().__init__(d.NRC.get(nrc, hex(nrc)))
        self.nrc = nrc


def require_length(request: bytes, length: int, at_least: bool = False) -> None:
    if len(request) < length if at_least else len(request) != length:
        raise Refused(0x13)


class Service:
    """One UDS service."""

    sid: ClassVar[int]
    sessions: ClassVar[frozenset[int]] = frozenset((DEFAULT, EXTENDED))
    #: sub-functions it knows (None: the service has none); their suppress bit is honoured
    sub_functions: ClassVar[frozenset[int] | None] = None

    def answer(self, request: bytes, server: UdsServer) -> bytes:
        raise NotImplementedError


class SessionControl(Service):
    """0x10: default and extended sessions; programming is refused (no bootloader here)."""

    sid = 0x10
    sub_functions = frozenset(d.SESSIONS.values())

    def answer(self, request: bytes, server: UdsServer) -> bytes:
        require_length(request, 2)
        session = request[1] & 0x7F
        if session == d.SESSIONS["programming"]:
            # from the default session a programming session is not reachable at all; in the
            # extended one it is a session this ECU has no conditions for (no flash loader)
            raise Refused(0x7E if server.session == DEFAULT else 0x22)
        server.session = session
        return bytes((0x50, session)) + struct.pack(">HH", d.P2_MS, d.P2_STAR_MS // 10)


class TesterPresent(Service):
    """0x3E: keeps a non-default session alive (the server restarts S3 on every request)."""

    sid = 0x3E
    sub_functions = frozenset((0x00,))

    def answer(self, request: bytes, server: UdsServer) -> bytes:
        require_length(request, 2)
        return bytes((0x7E, 0x00))


class EcuReset(Service):
    """0x11: hard and soft reset, only outside a run (a reset mid-stop would drop the brakes)."""

    sid = 0x11
    sub_functions = frozenset(d.RESETS.values())

    def answer(self, request: bytes, server: UdsServer) -> bytes:
        require_length(request, 2)
        if server.ecu.run_in_progress():
            raise Refused(0x22)
        server.reset_pending = request[1] & 0x7F
        return bytes((0x51, request[1] & 0x7F))


class ReadDataByIdentifier(Service):
    """0x22: one or more DIDs; those not supported are left out, none supported is out of range."""

    sid = 0x22

    def answer(self, request: bytes, server: UdsServer) -> bytes:
        require_length(request, 3, at_least=True)
        if len(request) % 2 != 1:
            raise Refused(0x13)
        numbers = [int.from_bytes(request[i : i + 2], "big") for i in range(1, len(request), 2)]
        known = [n for n in numbers if n in d.DID_BY_NUMBER]
        if not known:
            raise Refused(0x31)
        values = server.ecu.data(server.session)
        out = bytearray((0x62,))
        for number in known:
            out += number.to_bytes(2, "big") + d.DID_BY_NUMBER[number].encode(values[number])
        return bytes(out)


class ReadDtcInformation(Service):
    """0x19: the number of DTCs by status mask (0x01), the DTCs by mask (0x02), a snapshot
    record (0x04), an extended data record (0x06), the supported DTCs (0x0A)."""

    sid = 0x19
    sub_functions = frozenset((0x01, 0x02, 0x04, 0x06, 0x0A))

    def answer(self, request: bytes, server: UdsServer) -> bytes:
        memory, sub = server.memory, request[1] & 0x7F
        head = bytes((0x59, sub))
        if sub in (0x01, 0x02):
            require_length(request, 3)
            matching = memory.matching(request[2] & d.STATUS_AVAILABILITY)
            if sub == 0x01:
                return head + bytes((d.STATUS_AVAILABILITY, d.DTC_FORMAT_ISO14229)) + struct.pack(">H", len(matching))
            return head + bytes((d.STATUS_AVAILABILITY,)) + b"".join(_dtc(n, s) for n, s in matching)
        if sub == 0x0A:
            require_length(request, 2)
            records = memory.records.items()
            return head + bytes((d.STATUS_AVAILABILITY,)) + b"".join(_dtc(n, r.status) for n, r in records)
        require_length(request, 6)
        number, record_number = int.from_bytes(request[2:5], "big"), request[5]
        if number not in memory.records:
            raise Refused(0x31)
        record = memory.records[number]
        out = head + _dtc(number, record.status)
        if sub == 0x04:
            if record_number not in (d.SNAPSHOT_RECORD, 0xFF):
                raise Refused(0x31)
            if record.snapshot is not None:
                out += bytes((d.SNAPSHOT_RECORD, len(record.snapshot)))
                out += b"".join(did.to_bytes(2, "big") + data for did, data in record.snapshot.items())
            return out
        if record_number not in (*d.EXTENDED_RECORDS, 0xFF):
            raise Refused(0x31)
        counters = {d.OCCURRENCE_RECORD: record.occurrences, d.AGING_RECORD: record.aging}
        wanted = d.EXTENDED_RECORDS if record_number == 0xFF else (record_number,)
        return out + b"".join(bytes((k, counters[k])) for k in wanted)


def _dtc(number: int, status: int) -> bytes:
    return number.to_bytes(3, "big") + bytes((status,))


class ClearDiagnosticInformation(Service):
    """0x14: every DTC (group 0xFFFFFF) or one."""

    sid = 0x14

    def answer(self, request: bytes, server: UdsServer) -> bytes:
        require_length(request, 4)
        group = int.from_bytes(request[1:4], "big")
        if group != d.ALL_DTCS and group not in server.memory.records:
            raise Refused(0x31)
        server.memory.clear(group)
        return bytes((0x54,))


class RoutineControl(Service):
    """0x31: the valve test (routine 0x0201, one byte: the wheel 0-3), in the extended session
    and at standstill only; its start answers "response pending", then done."""

    sid = 0x31
    sessions = frozenset((EXTENDED,))
    sub_functions = frozenset((0x01, 0x02, 0x03))

    def answer(self, request: bytes, server: UdsServer) -> bytes:
        require_length(request, 4, at_least=True)
        sub, routine = request[1] & 0x7F, int.from_bytes(request[2:4], "big")
        if routine != d.VALVE_TEST_ROUTINE:
            raise Refused(0x31)
        test = server.valve_test
        if sub == 0x01:
            require_length(request, 5)
            if request[4] > 3:
                raise Refused(0x31)
            if test.running or server.ecu.run_in_progress() or not server.ecu.at_standstill():
                raise Refused(0x22)
            test.start(request[4], server.now)
            raise Refused(0x78)  # the positive response follows when the valves have cycled
        require_length(request, 4)
        if test.wheel is None:
            raise Refused(0x24)
        if sub == 0x02:
            if not test.running:
                raise Refused(0x24)
            test.stop()
        return bytes((0x71, sub)) + request[2:4] + bytes((test.status,))


SERVICES: dict[int, Service] = {
    s.sid: s
    for s in (
        SessionControl(),
        TesterPresent(),
        EcuReset(),
        ReadDataByIdentifier(),
        ReadDtcInformation(),
        ClearDiagnosticInformation(),
        RoutineControl(),
    )
}
