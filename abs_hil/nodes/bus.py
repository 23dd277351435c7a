"""Bus selection in one place, python-can style.

``--iface vcan0`` (any SocketCAN name) selects socketcan; ``--interface NAME --channel CH``
any python-can interface (virtual, udp_multicast, pcan, kvaser, ...); with neither,
python-can's own configuration file and ``CAN_INTERFACE``/``CAN_CHANNEL``/``CAN_CONFIG``
environment variables apply. Opening failures become one-line :class:`BusError` messages.
"""

from __future__ import annotations

import argparse
import errno
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Any

import can

VCAN_HELP = "create one with: modprobe vcan; ip link add dev {ch} type vcan; ip link set up {ch}"
MULTICAST_HELP = (
    "no route for IPv4 multicast here: in a private network namespace run "
    "'ip link set lo up; ip link set lo multicast on; ip route add 224.0.0.0/4 dev lo' first, "
    "or start the command with 'abs-hil netns -- '"
)
NO_BUS = "no bus given: use --iface vcan0, --interface NAME --channel CH, or a python-can configuration file"


class BusError(Exception):
    """A bus that cannot be opened; the message is one line and says what to do."""


@dataclass(frozen=True)
class BusSpec:
    """Which bus to open: plain data, so it can be handed to a thread or a child process."""

    interface: str | None = None
    channel: str | None = None
    options: tuple[tuple[str, Any], ...] = field(default_factory=tuple)

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> BusSpec:
        if args.iface and args.interface and args.interface != "socketcan":
            raise BusError("give either --iface (SocketCAN) or --interface, not both")
        options = tuple(parse_option(o) for o in (args.bus_option or ()))
        if args.iface:
            return cls("socketcan", args.iface, options)
        return cls(args.interface, args.channel, options)

    def to_args(self) -> list[str]:
        """The command-line arguments that select this bus in a child process."""
        out: list[str] = []
        if self.interface == "socketcan" and self.channel:
            out += ["--iface", self.channel]
        else:
            if self.interface:
                out += ["--interface", self.interface]
            if self.channel:
                out += ["--channel", self.channel]
        for key, value in self.options:
            out += ["--bus-option", f"{key}={value}"]
        return out

    def describe(self) -> str:
        return f"{self.interface or 'python-can config'}:{self.channel or 'default'}"


def parse_option(text: str) -> tuple[str, Any]:
    """``KEY=VALUE`` as a python-can bus argument, numbers and booleans converted."""
    key, sep, value = text.partition("=")
    if not sep or not key:
        raise BusError(f"--bus-option expects KEY=VALUE, got {text!r}")
    for convert in (int, float):
        try:
            return key, convert(value)
        except ValueError:
            pass
    return key, {"true": True, "false": False}.get(value.lower(), value)


def add_bus_arguments(parser: argparse.ArgumentParser) -> None:
    group = parser.add_argument_group("bus (default: python-can's configuration)")
    group.add_argument("--iface", metavar="NAME", help="SocketCAN interface, e.g. vcan0 or can0")
    group.add_argument("--interface", metavar="NAME", help="python-can interface: virtual, udp_multicast, pcan, ...")
    group.add_argument("--channel", metavar="CH", help="channel for --interface")
    group.add_argument(
        "--bus-option",
        action="append",
        metavar="KEY=VALUE",
        help="extra python-can bus argument, e.g. bitrate=1000000 (repeatable)",
    )


def open_bus(spec: BusSpec, filters: Iterable[int] | None = None) -> can.BusABC:
    """Open the bus; receive filters for the given IDs where the interface has them."""
    kwargs: dict[str, Any] = dict(spec.options)
    if filters is not None:
        kwargs["can_filters"] = [{"can_id": i, "can_mask": 0x7FF, "extended": False} for i in filters]
    if spec.interface is not None and spec.interface not in can.VALID_INTERFACES:
        known = ", ".join(sorted(can.VALID_INTERFACES))
        raise BusError(f"unknown interface {spec.interface!r}; python-can knows: {known}")
    if spec.interface == "udp_multicast":
        kwargs.setdefault("fd", False)
    if spec.interface == "virtual":
        kwargs.setdefault("preserve_timestamps", False)
    if spec.interface is None:
        try:
            config = can.util.load_config(config={"channel": spec.channel} if spec.channel else None)
        except (can.CanError, ValueError):  # python-can: 'Unknown interface type "None"'
            config = {}
        if not config.get("interface"):
            raise BusError(NO_BUS)
    try:
        return can.Bus(interface=spec.interface, channel=spec.channel, **kwargs)
    except BusError:
        raise
    except OSError as exc:
        raise BusError(_os_error_message(spec, exc)) from None
    except (can.CanError, ValueError, ImportError, NotImplementedError) as exc:
        if isinstance(exc.__cause__, OSError):
            raise BusError(_os_error_message(spec, exc.__cause__)) from None
        text = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        if spec.interface == "udp_multicast" and ("No such device" in text or "unreachable" in text):
            text = MULTICAST_HELP
        elif spec.interface == "socketcan" and ("No such device" in text or "ENODEV" in text):
            text = f"no CAN interface {spec.channel!r}: " + VCAN_HELP.format(ch=spec.channel)
        raise BusError(f"cannot open {spec.describe()}: {text}") from None


def _os_error_message(spec: BusSpec, exc: OSError) -> str:
    ch = spec.channel or "vcan0"
    if spec.interface == "udp_multicast" and exc.errno in (errno.ENODEV, errno.ENETUNREACH, errno.EADDRNOTAVAIL):
        return f"cannot open {spec.describe()}: {MULTICAST_HELP}"
    if exc.errno == errno.ENODEV:
        return f"no CAN interface {ch!r}: " + VCAN_HELP.format(ch=ch)
    if exc.errno == errno.EAFNOSUPPORT:
        return (
            f"cannot open {spec.describe()}: this kernel has no SocketCAN (AF_CAN unsupported); "
            "use --interface virtual or udp_multicast, or run inside vcan-vm"
        )
    return f"cannot open {spec.describe()}: {exc.strerror or exc}"
