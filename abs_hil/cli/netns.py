"""``abs-hil netns -- CMD``: run a command, or a shell, in a private network namespace where
``udp_multicast`` works between processes (two terminals' worth of nodes without vcan)."""

from __future__ import annotations

import argparse
import os

from abs_hil.cli.common import CliError
from abs_hil.tools.netns import NetnsError, run_in_netns


def add_subparser(sub: argparse._SubParsersAction) -> None:
    parser = sub.add_parser(
        "netns",
        help="run a command in a private network namespace (udp_multicast between processes)",
        description="Run CMD (default: your shell) in a fresh network namespace with multicast on its "
        "loopback, so that nodes on --interface udp_multicast find each other and nothing leaves the "
        "machine. Needs root or unprivileged user namespaces. Example: abs-hil netns -- sh -c "
        "'abs-hil controller --interface udp_multicast --channel 239.74.163.2 & "
        "abs-hil plant --interface udp_multicast --channel 239.74.163.2; kill -INT $!; wait'",
    )
    parser.add_argument("command", nargs=argparse.REMAINDER, metavar="-- CMD", help="the command and its arguments")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    command = args.command[1:] if args.command[:1] == ["--"] else args.command
    try:
        return run_in_netns(command or [os.environ.get("SHELL", "/bin/sh")])
    except NetnsError as exc:
        raise CliError(str(exc)) from None
    except FileNotFoundError as exc:
        raise CliError(f"{exc.filename}: no such command") from None
