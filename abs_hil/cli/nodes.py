"""Helpers shared by the bus subcommands: opening the bus, stopping on signals, nodes."""

from __future__ import annotations

import argparse
import signal
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import can

from abs_hil.cli.common import CliError, algo_values
from abs_hil.contract import secoc, secoc_fd
from abs_hil.contract.codec import Codec, DbcError
from abs_hil.nodes.bus import BusError, BusSpec, open_bus
from abs_hil.nodes.controller_node import ServiceConfig
from abs_hil.nodes.loop import RunConfig, controller_config, default_gains
from abs_hil.nodes.plant_node import PlantNodeConfig
from plant_emulator.scenario import Scenario


@contextmanager
def stop_on_signals() -> Iterator[threading.Event]:
    """An event set by SIGINT or SIGTERM (the previous handlers are restored after)."""
    stop = threading.Event()
    previous = {sig: signal.signal(sig, lambda *_: stop.set()) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield stop
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


def bus_spec(args: argparse.Namespace, prefix: str | None = None) -> BusSpec:
    """The bus the command line names (with ``prefix``: a gateway's side, a third node's bus)."""
    try:
        return BusSpec.from_args(args, prefix)
    except BusError as exc:
        raise CliError(str(exc)) from None


def bus_side(args: argparse.Namespace, prefix: str) -> BusSpec | None:
    """The bus named by the ``--PREFIX-...`` arguments, or None where none is."""
    return bus_spec(args, prefix) if BusSpec.given(args, prefix) else None


def load_codec(dbc: str | None) -> Codec:
    """The node's codec; a DBC that does not match the contract is a one-line error."""
    try:
        return Codec(dbc)
    except DbcError as exc:
        raise CliError(str(exc)) from None


def open_node_bus(spec: BusSpec, codec: Codec, listen: tuple[str, ...], ids: tuple[int, ...] = ()) -> can.BusABC:
    """Open the bus with receive filters for the messages the node listens to (and ``ids``)."""
    try:
        return open_bus(spec, filters=[codec.frame_id(n) for n in listen] + list(ids))
    except BusError as exc:
        raise CliError(str(exc)) from None


def service_config(args: argparse.Namespace, scenario: Scenario) -> ServiceConfig:
    """The controller service's setup from the command line, as the offline loop builds it."""
    gains = args.gains or default_gains(scenario, args.controller, args.paper_gains)
    cfg = RunConfig(
        controller=args.controller,
        actuator=args.actuator,  # what the ECU drives (abs-hil run: the plant's)
        gains=gains,
        control_period_s=args.control_period or 1.0 / getattr(args, "rate", 1000.0),  # run knows the plant's rate
        tire_model_error=args.tire_model_error,
        boundary_layer=args.boundary_layer,
        output=args.output,
        select_low_rear=args.select_low,
        algo_params=args.algo_params,
        algo_values=algo_values(args),
        truth_inputs=args.truth_inputs,
    )
    return ServiceConfig(
        algo=args.controller,
        controller=controller_config(cfg, gains),
        watchdog_cycles=args.watchdog_cycles,
        hold_cycles=args.hold_cycles,
        spin_us=args.spin,
        output=cfg.resolved_output,
        dbc=args.dbc,
        send_estimates=getattr(args, "send_estimates", False) or args.command == "run",
        secoc=args.secoc,
        secoc_key=args.secoc_key,
        fd=bool(getattr(args, "fd", False)),
        dtc_file=getattr(args, "dtc_file", None),
        diag_ids=getattr(args, "diag_ids", None) or ServiceConfig.diag_ids,
    )


def plant_config(
    args: argparse.Namespace, controller_label: str = "external", gains: tuple[float, float] | None = None
) -> PlantNodeConfig:
    from plant_emulator.plant import DEFAULT_PLANT_STEP_S

    return PlantNodeConfig(
        mode=args.mode,
        rate_hz=args.rate,
        actuator=args.actuator,
        plant_step_s=args.plant_step or DEFAULT_PLANT_STEP_S,
        command_timeout_s=args.command_timeout,
        max_command_age=args.max_command_age,
        resume_cycles=args.resume_cycles,
        resume_backoff_s=args.resume_backoff,
        command_deadline=args.command_deadline,
        spin_us=args.spin,
        wait_controller_s=args.wait_controller,
        dbc=args.dbc,
        secoc=args.secoc,
        secoc_key=args.secoc_key,
        fd=bool(getattr(args, "fd", False)),
        controller_label=controller_label,
        gains_label=gains,
    )


def add_dbc_argument(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--dbc", metavar="PATH", help="bus contract (default: the shipped dbc/abs_hil.dbc)")


def add_secoc_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--secoc",
        action="store_true",
        help="authenticated commands and RunControl (AES-CMAC, a freshness value; docs/bus.md): both nodes need it",
    )
    parser.add_argument(
        "--secoc-key",
        metavar="PATH",
        help=f"the SecOC key file: one 128-bit AES key as 32 hex digits (default: ${secoc.KEY_ENV})",
    )


def check_secoc(args: argparse.Namespace, codec: Codec) -> None:
    """With --secoc: a readable key and a contract with the authenticators (with --fd: the FD
    contract beside it), else one line (exit 2)."""
    if not getattr(args, "secoc", False):
        if getattr(args, "secoc_key", None):
            raise CliError("--secoc-key is for --secoc")
        return
    try:
        if getattr(args, "fd", False):
            secoc_fd.fd_layouts(codec)
        else:
            secoc.check_contract(codec)
        secoc.load_key(args.secoc_key)
    except secoc.SecOcError as exc:
        raise CliError(str(exc)) from None


def command_age(text: str) -> int | None:
    """--max-command-age: a number of cycles (0-15), or ``none``."""
    if text.lower() == "none":
        return None
    try:
        value = int(text)
    except ValueError:
        value = -1
    if not 0 <= value <= 15:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number of cycles in 0-15 (the counter's range) or none")
    return value


def cycle_fraction(text: str) -> float | None:
    """--command-deadline: a fraction of the cycle in (0, 1], or ``none``."""
    if text.lower() == "none":
        return None
    try:
        value = float(text)
    except ValueError:
        value = -1.0
    if not 0.0 < value <= 1.0:
        raise argparse.ArgumentTypeError(f"{text!r} is not a fraction of the cycle in (0, 1] or none")
    return value


def add_plant_node_arguments(parser: argparse.ArgumentParser) -> None:
    from abs_hil.cli.common import cycle_rate, non_negative_float, positive_float, positive_int

    parser.add_argument(
        "--mode",
        choices=("lockstep", "realtime"),
        default="lockstep",
        help="lockstep: wait for each cycle's command; realtime: step against the wall clock",
    )
    parser.add_argument("--rate", type=cycle_rate, default=1000.0, metavar="HZ", help="cycle rate (default 1000)")
    parser.add_argument(
        "--command-timeout",
        type=positive_float,
        default=None,
        metavar="S",
        help="realtime: fall back to base braking after this long without a valid command "
        "(default 0.01, but at least two cycles: 0.04 at 50 Hz)",
    )
    parser.add_argument(
        "--max-command-age",
        type=command_age,
        default=0,
        metavar="N",
        help="realtime: discard a command answering a sensor cycle more than N cycles old "
        "(default 0: it must answer the cycle last published; none: off)",
    )
    parser.add_argument(
        "--command-deadline",
        type=cycle_fraction,
        default=0.8,
        metavar="F",
        help="realtime: discard a command for the cycle just published that arrives later than F of the cycle "
        "after it (default 0.8; none: off)",
    )
    parser.add_argument(
        "--resume-cycles",
        type=positive_int,
        default=3,
        metavar="N",
        help="after a fallback to base braking, resume ABS once N cycles in a row brought a valid command (default 3)",
    )
    parser.add_argument(
        "--resume-backoff",
        type=non_negative_float,
        default=0.1,
        metavar="S",
        help="each further fallback in a stop doubles --resume-cycles, up to S seconds of cycles (default 0.1; "
        "0: never)",
    )
    parser.add_argument(
        "--wait-controller",
        type=float,
        default=5.0,
        metavar="S",
        help="wait this long for a controller's status frame before the stop starts",
    )


def add_controller_node_arguments(parser: argparse.ArgumentParser) -> None:
    from abs_hil.cli.common import int_in, positive_int

    parser.add_argument(
        "--watchdog-cycles",
        type=positive_int,
        default=3,
        metavar="N",
        help="go passive after N control periods without a valid sensor cycle (default 3)",
    )
    parser.add_argument(
        "--hold-cycles",
        type=int_in(0, 7, " (a held frame must not look like a new one)"),
        default=1,
        metavar="N",
        help="replace a sensor frame missing from a cycle by its last value if at most N cycles old (default 1)",
    )
    parser.add_argument(
        "--send-estimates",
        action="store_true",
        help="send the controller's estimate to the bench every status period (AbsVehicleEstimate, "
        "AbsLoadEstimate; abs-hil run and faults always do)",
    )
    add_diag_arguments(parser)
    parser.add_argument(
        "--dtc-file",
        type=dtc_file,
        metavar="FILE",
        help="keep the DTC memory in FILE across restarts, written atomically "
        "(default: none, in the process's memory only)",
    )


def dtc_file(text: str) -> str:
    """--dtc-file: a file in a directory that exists (written atomically beside it), made absolute
    so that a node started elsewhere keeps the same file."""
    from abs_hil.cli.common import writable_file

    return str(Path(writable_file(text)).resolve())


def diag_ids(text: str) -> tuple[int, int, int]:
    """--diag-ids: three 11-bit CAN IDs, request,response,functional (0x7E0,0x7E8,0x7DF)."""
    try:
        ids = tuple(int(part, 0) for part in text.split(","))
    except ValueError:
        ids = ()
    if len(ids) != 3 or not all(0 <= i <= 0x7FF for i in ids) or len(set(ids)) != 3:
        raise argparse.ArgumentTypeError(f"expected three different 11-bit IDs REQ,RESP,FUNC, got {text!r}")
    return ids  # type: ignore[return-value]


def add_diag_arguments(parser: argparse.ArgumentParser) -> None:
    """The UDS IDs, for the controller's server and the tester alike."""
    request_id, response_id, functional_id = ServiceConfig.diag_ids
    parser.add_argument(
        "--diag-ids",
        type=diag_ids,
        metavar="REQ,RESP,FUNC",
        help="UDS over ISO-TP: physical request, response and functional request IDs "
        f"(default {request_id:#X},{response_id:#X},{functional_id:#X}, named in dbc/diagnostics.dbc)",
    )


def add_realtime_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--rt-priority",
        type=int,
        metavar="N",
        help="run under SCHED_FIFO at priority N (1-99) where permitted (root or CAP_SYS_NICE)",
    )
    parser.add_argument("--cpu", type=int, metavar="K", help="pin the node to CPU K where permitted")
    add_spin_argument(parser)


def spin_us(text: str) -> float:
    """--spin: microseconds, 0 or more."""
    try:
        value = float(text)
    except ValueError:
        value = -1.0
    if not 0.0 <= value <= 1e6:
        raise argparse.ArgumentTypeError(f"expected microseconds in 0-1000000, got {text!r}")
    return value


def add_spin_argument(parser: argparse.ArgumentParser) -> None:
    from abs_hil.nodes.realtime import default_spin_us

    parser.add_argument(
        "--spin",
        type=spin_us,
        default=default_spin_us(),
        metavar="US",
        help="poll the bus instead of sleeping for this many microseconds where the other node's frame "
        "is due (realtime: around the next cycle; lockstep: after each cycle; waking from a sleep costs "
        "0.1-0.5 ms; default 300, 0 on a one-CPU machine: always sleep)",
    )


def apply_realtime(args: argparse.Namespace, name: str) -> None:
    """Apply --rt-priority and --cpu; say on stderr what could not be applied, and go on."""
    import sys

    from abs_hil.nodes.realtime import realtime_setup

    if args.rt_priority is not None and not 1 <= args.rt_priority <= 99:
        raise CliError("--rt-priority must be in 1-99")
    for note in realtime_setup(args.rt_priority, args.cpu):
        print(f"abs-hil {name}: {note}; running on at normal priority", file=sys.stderr, flush=True)
