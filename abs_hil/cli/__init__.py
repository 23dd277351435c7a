"""The ``abs-hil`` command: one small module per subcommand, as in cantools."""

from __future__ import annotations

import argparse
import logging
import os
import re
import signal
import sys
from collections.abc import Sequence
from importlib.metadata import version
from typing import NoReturn

from abs_hil.cli import (
    bench,
    benchmark,
    busload,
    compliance,
    controller,
    controllers,
    decode,
    diag,
    echo,
    envelope,
    faults,
    inject,
    kpi,
    log,
    monitor,
    netns,
    plant,
    plot,
    replay,
    report,
    run,
    simulate,
    sweep,
    sweep_report,
    tune,
)
from abs_hil.cli.common import CliError, check_controller_arguments
from abs_hil.controllers.guard import ControllerError

SUBCOMMANDS = (
    run,
    simulate,
    sweep,
    sweep_report,
    tune,
    compliance,
    envelope,
    report,
    plant,
    controller,
    controllers,
    diag,
    log,
    decode,
    replay,
    kpi,
    plot,
    monitor,
    inject,
    faults,
    benchmark,
    bench,
    echo,
    busload,
    netns,
)


class UsageError(Exception):
    """A command line that cannot be run; the message is one line."""


class _HelpFormatter(argparse.HelpFormatter):
    """Every option's help states its default, from the code, where the text does not already."""

    def _get_help_string(self, action: argparse.Action) -> str | None:
        text = action.help or ""
        stated = "default" in text or not action.option_strings or action.nargs == 0
        if stated or action.default in (None, argparse.SUPPRESS, "", []):
            return text
        return f"{text} (default %(default)s)"


class _Parser(argparse.ArgumentParser):
    """argparse, but a wrong flag gives one line and exit code 2, not the usage block; and a
    negative value list such as ``--gains -1,-1`` reaches its option (to be judged there)
    rather than reading as an unknown flag."""

    def __init__(self, *args, **kwargs) -> None:
        kwargs.setdefault("formatter_class", _HelpFormatter)
        super().__init__(*args, **kwargs)
        self._negative_number_matcher = re.compile(r"^-\d*\.?\d+([eE][-+]?\d+)?(,-?\d*\.?\d+([eE][-+]?\d+)?)*$")

    def error(self, message: str) -> NoReturn:
        raise UsageError(f"{self.prog}: {message} (see {self.prog} --help)")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="abs-hil", description="ABS controller development and HIL testing over CAN.")
    parser.add_argument("--version", action="version", version=f"abs-hil {version('abs-hil')}")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser, metavar="COMMAND")
    for module in SUBCOMMANDS:
        module.add_subparser(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the console script; returns the process exit code."""
    # python-can logs opening failures itself; we report them once, in one line.
    logging.getLogger("can").addHandler(logging.NullHandler())
    command = "abs-hil"
    try:
        argv = list(sys.argv[1:] if argv is None else argv)
        args = build_parser().parse_args(argv)
        args.argv = argv  # a subcommand may run itself again elsewhere (faults in a namespace)
        command = f"abs-hil {args.command}"
        check_controller_arguments(args)
        return int(args.func(args) or 0)
    except ControllerError as exc:  # the controller's own code failed: the stop ended there
        print(f"{command}: {exc}", file=sys.stderr)
        return 1
    except UsageError as exc:
        print(exc, file=sys.stderr)
        return 2
    except CliError as exc:
        print(f"abs-hil: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
    except BrokenPipeError:  # the reader went away (``| head``): nothing more to say
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 141


def entry() -> NoReturn:
    """The process's entry (``abs-hil``, ``python -m abs_hil``): a Ctrl-C that comes once the
    command has finished and printed (a stop forwarded just as it ended) has nothing left to
    stop, and must not turn a finished command's exit into death by SIGINT."""
    code = main()
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    sys.exit(code)
