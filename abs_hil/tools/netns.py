"""A private network namespace with IPv4 multicast on its own loopback: where two processes
talk over python-can's ``udp_multicast`` without SocketCAN, and nothing leaves the machine."""

from __future__ import annotations

import os
import shlex
import subprocess

#: Loopback up, multicast on it, and the multicast range routed to it.
NETNS_SETUP = "ip link set lo up && ip link set lo multicast on && ip route add 224.0.0.0/4 dev lo"


class NetnsError(Exception):
    """No private network namespace can be made here; the message is one line."""


def unshare_command() -> list[str]:
    """``unshare -n`` as root; elsewhere with a user namespace of its own (``-r``)."""
    return ["unshare", "-n"] if os.geteuid() == 0 else ["unshare", "-rn"]


def in_netns(script: str) -> list[str]:
    """The command line that runs a shell script in a fresh namespace, after the set-up."""
    return [*unshare_command(), "sh", "-c", f"{NETNS_SETUP} && {script}"]


def check_netns() -> None:
    """Raise :class:`NetnsError` unless a namespace can be made and set up here."""
    try:
        probe = subprocess.run([*unshare_command(), "sh", "-c", NETNS_SETUP], capture_output=True, text=True)
    except FileNotFoundError:
        raise NetnsError("unshare (util-linux) is not installed") from None
    if probe.returncode != 0:
        reason = (probe.stderr.strip().splitlines() or ["unknown error"])[-1]
        raise NetnsError(f"cannot make a private network namespace ({reason}); run as root")


def run_in_netns(argv: list[str]) -> int:
    """Run a command in a fresh namespace and return its exit code."""
    check_netns()
    return subprocess.run(in_netns("exec " + " ".join(shlex.quote(a) for a in argv))).returncode
