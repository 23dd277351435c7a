"""The campaign's DTC reading: the tester (abs-hil diag's, over udsoncan) clears the
controller's DTC memory before a case and reads it after the stop, on the controller's bus."""

from __future__ import annotations

from typing import NamedTuple

from abs_hil.contract import diagnostics as d
from abs_hil.nodes.bus import BusError, BusSpec, open_bus
from abs_hil.tools.diag import DiagError, Tester

#: How long the campaign's tester waits for each response [s] (a loaded host's controller
#: answers between cycles, within milliseconds; this is the margin for a stalled one).
TESTER_TIMEOUT_S = 3.0


class Asked(NamedTuple):
    """What a tester's visit gave: the DTCs' statuses, what went wrong, the frames it sent."""

    dtcs: dict[str, int]
    error: str | None
    frames_sent: int


def _ask(spec: BusSpec, ids: tuple[int, int, int], clear: bool) -> Asked:
    try:
        bus = open_bus(spec, filters=[ids[1]])
    except BusError as exc:
        return Asked({}, str(exc), 0)
    tester = Tester(bus, ids, TESTER_TIMEOUT_S)
    try:
        with tester.session():
            if clear:
                tester.clear_dtcs()
                return Asked({}, None, tester.frames_sent)
            statuses = {x["dtc"]: x["status"] for x in tester.supported_dtcs()["dtcs"]}
            return Asked(statuses, None, tester.frames_sent)
    except DiagError as exc:
        return Asked({}, str(exc), tester.frames_sent)
    finally:
        bus.shutdown()


def clear_dtcs(spec: BusSpec, ids: tuple[int, int, int]) -> Asked:
    """Clear every DTC."""
    return _ask(spec, ids, clear=True)


def case_dtcs(spec: BusSpec, ids: tuple[int, int, int], cleared: bool) -> Asked:
    """The DTCs the case set, with their status: failed since the clear (after ``cleared``), or
    in the last operation cycle."""
    asked = _ask(spec, ids, clear=False)
    bit = d.FAILED_SINCE_CLEAR if cleared else d.TEST_FAILED_THIS_CYCLE
    return asked._replace(dtcs={code: status for code, status in asked.dtcs.items() if status & bit})
