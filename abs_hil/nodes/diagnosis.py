"""From what the controller service found to DTCs: each operation cycle (one run) opens
with the service's counts, every status period reports the faults found so far, and its end
says which tests completed (docs/diagnostics.md has the table)."""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

from abs_hil.contract import diagnostics as d
from abs_hil.nodes.dtc import DtcMemory

#: Rejected frames of one E2E cause (CRC, alive counter) in one operation cycle above which
#: its DTC is set: a single corrupted frame is the bus's normal life, a stream of them is not.
E2E_THRESHOLD = 10
#: The DTCs of the sensor monitoring, not tested on truth inputs (the bench's, not sensors).
SENSOR_DTCS = frozenset(
    d.DTC_BY_FAULT[f].number
    for f in ("inertial_sensor", *(f"wheel_{w}_{k}" for w in d.WHEELS for k in ("signal_lost", "stuck", "erratic")))
)


class Findings(NamedTuple):
    """What the service knows now; the counts are totals since it started."""

    wheel_kinds: tuple[str | None, ...]  # per wheel, why its sensor is lost (None: it is not)
    inertial_fault: bool
    sensor_timeout: bool  # the watchdog tripped and no sensor cycle came since
    driver_demand_stale: bool
    command_path_lost: bool  # the plant in base braking while we command
    law_failed: bool
    cycles: int  # sensor cycles answered
    crc_rejections: int
    counter_rejections: int
    run_control_rejected: int
    foreign_sender: int


class DtcMonitor:
    """The DTC memory's operation cycles, driven by the service's findings."""

    def __init__(self, memory: DtcMemory, monitored: bool) -> None:
        self.memory = memory
        self.monitored = monitored  # the sensor monitoring runs (estimated inputs)
        self._base: Findings | None = None

    @property
    def cycle_open(self) -> bool:
        return self._base is not None

    def start(self, now: Findings) -> None:
        """A run begins: a new operation cycle, counted from the service's totals now."""
        self.memory.start_cycle()
        self._base = now

    def failing(self, now: Findings) -> list[str]:
        """The faults of this operation cycle so far, by the monitor's key."""
        base = self._base or now
        faults = [f"wheel_{w}_{kind}" for w, kind in zip(d.WHEELS, now.wheel_kinds, strict=True) if kind]
        flags = {
            "inertial_sensor": now.inertial_fault,
            "sensor_timeout": now.sensor_timeout,
            "driver_demand_timeout": now.driver_demand_stale,
            "command_path_lost": now.command_path_lost,
            "control_law_failed": now.law_failed,
            "e2e_crc": now.crc_rejections - base.crc_rejections > E2E_THRESHOLD,
            "e2e_counter": now.counter_rejections - base.counter_rejections > E2E_THRESHOLD,
            "run_control_rejected": now.run_control_rejected > base.run_control_rejected,
            "foreign_sender": now.foreign_sender > base.foreign_sender,
        }
        return faults + [k for k, v in flags.items() if v]

    def observe(self, now: Findings, snapshot: Callable[[], dict[int, bytes]]) -> list[str]:
        """Report this cycle's faults to the memory; the DTCs whose status changed (text form)."""
        if self._base is None:
            return []
        changed, taken = [], None
        for fault in self.failing(now):
            dtc = d.DTC_BY_FAULT[fault]
            taken = taken if taken is not None else snapshot()
            if self.memory.fail(dtc.number, taken):
                changed.append(dtc.code)
        return changed

    def end(self, now: Findings, snapshot: Callable[[], dict[int, bytes]]) -> list[str]:
        """The run is over: its last faults, then every test it completed (none if it answered
        no sensor cycle; the sensor monitoring's only on estimated inputs)."""
        if self._base is None:
            return []
        changed = self.observe(now, snapshot)
        tested = set(self.memory.records) if now.cycles > self._base.cycles else set()
        if not self.monitored:
            tested -= SENSOR_DTCS
        self.memory.end_cycle(tested)
        self._base = None
        return changed
