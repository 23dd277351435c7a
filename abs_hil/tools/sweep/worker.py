"""The set-up of an embedded cluster's worker processes (a Dask preload module)."""

from __future__ import annotations

import signal


def dask_setup(worker: object) -> None:
    """Ctrl-C is the client's: it closes the cluster, and its workers with it, in order. A
    worker of the terminal's process group that took the SIGINT itself would die mid-close
    and print the scheduler's broken connections."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
