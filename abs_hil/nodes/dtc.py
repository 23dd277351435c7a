"""The controller's DTC memory, as an ECU keeps it: the status byte of ISO 14229-1 Annex D
per DTC over operation cycles (one run, one stop), confirmation and aging, a snapshot at the
first failure, occurrence and aging counters, kept in a file written atomically.

The rules (docs/diagnostics.md states them with the standard's wording):

- an operation cycle's start sets testNotCompletedThisOperationCycle and clears
  testFailedThisOperationCycle;
- a failure sets testFailed, testFailedThisOperationCycle, pendingDTC and
  testFailedSinceLastClear and clears both not-completed bits; the DTC's ``confirm_cycles``-th
  operation cycle in a row with a failure confirms it (and requests the lamp, if it has one):
  the first for a fault that lights the ABS warning lamp, which must tell the driver at once,
  the second for the bus-integrity DTCs;
- a cycle that completed the test without a failure clears testFailed and pendingDTC, puts
  the lamp request out, and counts towards aging: after ``AGING_CYCLES`` such cycles a
  confirmed DTC heals (its confirmed bit cleared; testFailedSinceLastClear stays until a clear);
- a clear puts every DTC back to ``STATUS_AFTER_CLEAR`` (0x50) with no snapshot and no counters.

Saving happens on a writer thread from a copy made between cycles (the loop only serialises):
each write goes to a temporary file, is flushed to the disk and renamed over the old one, so
a process killed at any moment leaves the last complete file. A file that does not load is
set aside as ``NAME.damaged`` and reported, and the memory starts empty.
"""

from __future__ import annotations

import json
import os
import threading
from dataclasses import dataclass, field
from pathlib import Path

from abs_hil.contract import diagnostics as d

#: Clean operation cycles after which a confirmed DTC heals.
AGING_CYCLES = 3
#: The counters saturate at a byte, as they are reported.
COUNTER_MAX = 255
FILE_FORMAT, FILE_VERSION = "abs-hil dtc memory", 1


@dataclass
class DtcRecord:
    """One DTC's state: the status byte, its counters, its first failure's snapshot."""

    status: int = d.STATUS_AFTER_CLEAR
    occurrences: int = 0  # operation cycles with a failure since the clear
    failed_in_row: int = 0  # towards confirmation; a clean cycle resets it
    aging: int = 0  # clean operation cycles since the last failure
    snapshot: dict[int, bytes] | None = None  # DID -> its bytes at the first failure

    def to_json(self) -> dict:
        snapshot = None if self.snapshot is None else {f"{k:04X}": v.hex() for k, v in self.snapshot.items()}
        return {
            "status": self.status,
            "occurrences": self.occurrences,
            "failed_in_row": self.failed_in_row,
            "aging": self.aging,
            "snapshot": snapshot,
        }

    @classmethod
    def from_json(cls, data: dict) -> DtcRecord:
        snapshot = data["snapshot"]
        record = cls(
            status=int(data["status"]),
            occurrences=int(data["occurrences"]),
            failed_in_row=int(data["failed_in_row"]),
            aging=int(data["aging"]),
            snapshot=None if snapshot is None else {int(k, 16): bytes.fromhex(v) for k, v in snapshot.items()},
        )
        if not 0 <= record.status <= 0xFF:
            raise ValueError(f"status {record.status} is not a byte")
        return record


@dataclass
class DtcMemory:
    """Every DTC of ``diagnostics.DTCS`` and its record; ``path`` None keeps it in memory only."""

    path: Path | None = None
    records: dict[int, DtcRecord] = field(default_factory=lambda: {x.number: DtcRecord() for x in d.DTCS})
    cycle_open: bool = False
    #: what went wrong loading the file (None: it loaded, or there was none)
    load_problem: str | None = None
    writes: int = 0
    write_errors: int = 0

    def __post_init__(self) -> None:
        self._failed_this_cycle: set[int] = set()
        self._pending_text: str | None = None
        self._wake = threading.Condition()
        self._writer: threading.Thread | None = None
        self._written = 0  # texts handed over so far that are on the disk
        self._handed = 0
        if self.path is not None:
            self.path = Path(self.path)
            self._load()

    # --- operation cycles ------------------------------------------------------------------
    def start_cycle(self) -> None:
        """An operation cycle (a run) begins."""
        for r in self.records.values():
            r.status = (r.status & ~d.TEST_FAILED_THIS_CYCLE) | d.NOT_COMPLETED_THIS_CYCLE
        self._failed_this_cycle.clear()
        self.cycle_open = True
        self._save()

    def fail(self, number: int, snapshot: dict[int, bytes]) -> bool:
        """The DTC's test failed now; True if its status changed (the caller logs it)."""
        r = self.records[number]
        before = r.status
        if number not in self._failed_this_cycle:
            self._failed_this_cycle.add(number)
            r.occurrences = min(r.occurrences + 1, COUNTER_MAX)
            r.failed_in_row = min(r.failed_in_row + 1, COUNTER_MAX)
            r.aging = 0
        r.status |= d.TEST_FAILED | d.TEST_FAILED_THIS_CYCLE | d.PENDING | d.FAILED_SINCE_CLEAR
        r.status &= ~(d.NOT_COMPLETED_THIS_CYCLE | d.NOT_COMPLETED_SINCE_CLEAR)
        dtc = d.DTC_BY_NUMBER[number]
        if r.failed_in_row >= dtc.confirm_cycles:
            r.status |= d.CONFIRMED | (d.WARNING_INDICATOR if dtc.lamp else 0)
        took = r.snapshot is None
        if took:
            r.snapshot = dict(snapshot)
        changed = r.status != before or took
        if changed:
            self._save()
        return changed

    def end_cycle(self, tested: set[int]) -> None:
        """The operation cycle is over; ``tested`` are the DTCs whose tests completed in it."""
        for number in tested - self._failed_this_cycle:
            r = self.records[number]
            r.status &= ~(d.TEST_FAILED | d.PENDING | d.WARNING_INDICATOR)
            r.status &= ~(d.NOT_COMPLETED_THIS_CYCLE | d.NOT_COMPLETED_SINCE_CLEAR)
            r.failed_in_row = 0
            if r.status & d.CONFIRMED:
                r.aging = min(r.aging + 1, COUNTER_MAX)
                if r.aging >= AGING_CYCLES:
                    r.status &= ~d.CONFIRMED
        self.cycle_open = False
        self._save()

    def clear(self, group: int = d.ALL_DTCS) -> None:
        """ClearDiagnosticInformation: every DTC (``ALL_DTCS``) or one; KeyError if no such DTC."""
        if group != d.ALL_DTCS and group not in self.records:
            raise KeyError(group)
        numbers = list(self.records) if group == d.ALL_DTCS else [group]
        for number in numbers:
            self.records[number] = DtcRecord()
        self._failed_this_cycle.difference_update(numbers)
        self._save()

    # --- reading -----------------------------------------------------------------------------
    def matching(self, mask: int) -> list[tuple[int, int]]:
        """(DTC, status) of every DTC whose status has a bit of ``mask`` (ReadDTCInformation 0x02)."""
        return [(n, r.status) for n, r in self.records.items() if r.status & mask]

    def status_of(self, number: int) -> int:
        return self.records[number].status

    # --- the file ----------------------------------------------------------------------------
    def text(self) -> str:
        """The file's content: only DTCs that differ from a cleared one."""
        kept = {d.dtc_code(n): r.to_json() for n, r in self.records.items() if r != DtcRecord()}
        return json.dumps({"format": FILE_FORMAT, "version": FILE_VERSION, "dtcs": kept}, indent=1) + "\n"

    def _load(self) -> None:
        assert self.path is not None
        for left in self.path.parent.glob(f".{self.path.name}.*.tmp"):  # a write a kill cut short
            left.unlink(missing_ok=True)
        try:
            text = self.path.read_text()
        except FileNotFoundError:
            return
        except OSError as exc:
            self.load_problem = f"cannot read {self.path}: {exc.strerror}"
            return
        try:
            data = json.loads(text)
            if data.get("format") != FILE_FORMAT or data.get("version") != FILE_VERSION:
                raise ValueError("not an abs-hil DTC memory of this version")
            loaded = {d.dtc_number(code): DtcRecord.from_json(rec) for code, rec in data["dtcs"].items()}
            unknown = set(loaded) - set(self.records)
            if unknown:
                raise ValueError(f"unknown DTC {d.dtc_code(min(unknown))}")
        except (ValueError, KeyError, TypeError, AttributeError) as exc:
            damaged = self.path.with_name(self.path.name + ".damaged")
            os.replace(self.path, damaged)
            self.load_problem = f"{self.path} is damaged ({exc}); set aside as {damaged.name}, starting empty"
            return
        self.records.update(loaded)

    def _save(self) -> None:
        """Hand the current text to the writer thread (the newest replaces one not yet written)."""
        if self.path is None:
            return
        text = self.text()
        with self._wake:
            self._pending_text = text
            self._handed += 1
            if self._writer is None:
                self._writer = threading.Thread(target=self._write_loop, name="dtc-writer", daemon=True)
                self._writer.start()
            self._wake.notify()

    def flush(self, timeout_s: float = 5.0) -> bool:
        """Wait until everything handed over is on the disk; False if that took over ``timeout_s``."""
        with self._wake:
            return self._wake.wait_for(lambda: self._written >= self._handed, timeout=timeout_s)

    def _write_loop(self) -> None:
        while True:
            with self._wake:
                self._wake.wait_for(lambda: self._pending_text is not None)
                text, self._pending_text, upto = self._pending_text, None, self._handed
            try:
                write_atomically(self.path, text)  # type: ignore[arg-type]
                self.writes += 1
            except OSError:
                self.write_errors += 1
            with self._wake:
                self._written = upto
                self._wake.notify_all()


def write_atomically(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` so that a reader (or a crash) sees the old file or the new one,
    never a part: a temporary file beside it, flushed to the disk, renamed over it."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    with open(tmp, "w") as f:
        f.write(text)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)
    folder = os.open(path.parent, os.O_DIRECTORY)
    try:
        os.fsync(folder)
    finally:
        os.close(folder)
