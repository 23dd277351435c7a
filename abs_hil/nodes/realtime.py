"""What a real-time Python loop needs: no cyclic GC pauses inside the loop, and, where
permitted, a real-time scheduling class and a CPU of its own."""

from __future__ import annotations

import gc
import os
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path


@contextmanager
def no_gc_pauses() -> Iterator[None]:
    """Disable the cyclic garbage collector for the loop (refcounting still frees the
    loop's acyclic garbage), collect once before and after."""
    was_enabled = gc.isenabled()
    gc.collect()
    gc.disable()
    try:
        yield
    finally:
        if was_enabled:
            gc.enable()
        gc.collect()


def realtime_setup(priority: int | None, cpu: int | None) -> list[str]:
    """Run this process under SCHED_FIFO at ``priority`` and pinned to ``cpu``, where the
    system permits it; return one line per setting that could not be applied (harmless:
    the node runs on at normal priority)."""
    notes = []
    if cpu is not None:
        try:
            os.sched_setaffinity(0, {cpu})
        except (OSError, ValueError, AttributeError) as exc:
            notes.append(f"cannot pin to CPU {cpu}: {getattr(exc, 'strerror', None) or exc}")
    if priority is not None:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        except (OSError, ValueError, AttributeError) as exc:
            notes.append(f"cannot use SCHED_FIFO {priority}: {getattr(exc, 'strerror', None) or exc}")
    return notes


def host_cpu_ticks() -> tuple[int, int] | None:
    """The machine's CPU time so far, as (stolen, all) clock ticks from /proc/stat (None where
    there is none): what a hypervisor gave to other guests counts as stolen."""
    try:
        fields = Path("/proc/stat").read_text().split("\n", 1)[0].split()[1:]
    except OSError:
        return None
    ticks = [int(x) for x in fields[:8]]
    return (ticks[7], sum(ticks)) if len(ticks) == 8 else None


def host_steal_pct(start: tuple[int, int] | None, end: tuple[int, int] | None) -> float | None:
    """The share of the machine's CPU time between two readings that its hypervisor took [%]."""
    if start is None or end is None or end[1] <= start[1]:
        return None
    return round(100.0 * (end[0] - start[0]) / (end[1] - start[1]), 1)


def default_spin_us() -> float:
    """How long a realtime node polls where the other node's frame is due [us]: 300, and 0 on
    a one-CPU machine, where a poller only delays its peer."""
    return 300.0 if (os.cpu_count() or 1) > 1 else 0.0
