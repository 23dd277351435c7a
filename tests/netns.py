"""Running commands in a private network namespace (udp_multicast on its own loopback)
and in vcan-vm (real SocketCAN): helpers and skip conditions for the tests."""

from __future__ import annotations

import functools
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from abs_hil.tools.netns import NetnsError, check_netns
from abs_hil.tools.netns import in_netns as netns_command

ROOT = Path(__file__).resolve().parents[1]
GROUP = "239.74.163.2"
VCAN_VM = Path(os.environ.get("VCAN_VM", ROOT.parent / "shared" / "tools" / "vcan-vm" / "vcan-vm"))
ABS_HIL = f"{sys.executable} -m abs_hil"


@functools.cache
def netns_reason() -> str | None:
    """Why a private network namespace cannot be used here, or None (the product's own check)."""
    if not shutil.which("ip"):
        return "ip (iproute2) not installed"
    try:
        check_netns()
    except NetnsError as exc:
        return str(exc)
    return None


#: A multi-process test over udp_multicast in a private namespace: slow, and skipped with the
#: reason where no namespace can be made (``pytestmark = NETNS`` for a whole module).
NETNS = [pytest.mark.slow, pytest.mark.skipif(netns_reason() is not None, reason=str(netns_reason()))]


def needs_netns(test):
    for mark in NETNS:
        test = mark(test)
    return test


def in_netns(script: str, timeout: float = 300) -> subprocess.CompletedProcess:
    """Run a shell script inside a fresh private network namespace (never the host's)."""
    return subprocess.run(
        netns_command(script),
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=timeout,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
    )


@functools.cache
def vcan_reason() -> str | None:
    """Why vcan-vm cannot run here, or None."""
    if not VCAN_VM.is_file():
        return f"vcan-vm not found at {VCAN_VM}"
    missing = [tool for tool in ("linux", "insmod", "ip", "candump") if not shutil.which(tool)]
    if missing:
        return f"vcan-vm needs {', '.join(missing)} (apt-get install user-mode-linux kmod iproute2 can-utils)"
    return None


#: A test over real SocketCAN in vcan-vm: slow, and skipped with the reason where it cannot run.
VCAN = [pytest.mark.slow, pytest.mark.skipif(vcan_reason() is not None, reason=str(vcan_reason()))]


def needs_vcan(test):
    for mark in VCAN:
        test = mark(test)
    return test


def in_vcan_vm(script: str, timeout: float = 600) -> subprocess.CompletedProcess:
    """Run a bash script inside vcan-vm, next to a real vcan0. The physics runs as plain
    Python there (NUMBA_DISABLE_JIT): the guest's one CPU took up to 10 s to import numba,
    longer than a restarted node may take; these tests are about the bus, not speed."""
    env = {**os.environ, "PYTHONPATH": str(ROOT), "MPLCONFIGDIR": "/tmp"}
    return subprocess.run(
        [str(VCAN_VM), "--timeout", str(int(timeout)), "--", "bash", "-c", f"export NUMBA_DISABLE_JIT=1; {script}"],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=timeout + 60,
        env=env,
    )
