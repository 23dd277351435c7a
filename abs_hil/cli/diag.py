"""``abs-hil diag``: a UDS tester for the controller (udsoncan's client over ISO-TP)."""

from __future__ import annotations

import argparse
import sys

from abs_hil.cli.common import CliError, add_format_argument, positive_float, print_json
from abs_hil.cli.nodes import add_diag_arguments, bus_spec
from abs_hil.contract import diagnostics as d
from abs_hil.nodes.bus import BusError, add_bus_arguments, open_bus
from abs_hil.nodes.controller_node import ServiceConfig
from abs_hil.tools.diag import DiagError, Tester


def _number(text: str, base: int, high: int, what: str) -> int:
    """An integer argument in 0..``high``, read in ``base`` (0: as Python writes it)."""
    try:
        value = int(text, base)
    except ValueError:
        value = -1
    if not 0 <= value <= high:
        raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}")
    return value


def _mask(text: str) -> int:
    return _number(text, 0, 0xFF, "a status mask 0-0xFF")


def _did(text: str) -> int:
    return _number(text, 16, 0xFFFF, "a 16-bit DID in hex such as F190")


def _dtc(text: str) -> int:
    try:
        return d.dtc_number(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a DTC such as C0035-31 or 0x403531, got {text!r}") from None


def add_subparser(sub: argparse._SubParsersAction) -> None:
    parser = sub.add_parser(
        "diag",
        help="a UDS tester: sessions, DTCs, snapshots, DIDs, the valve test, reset",
        description="Talk to the controller's UDS server over ISO-TP on the bus (udsoncan's client). "
        "A negative response or no response within --timeout is one line and exit 1.",
    )
    add_bus_arguments(parser)
    add_diag_arguments(parser)
    parser.add_argument(
        "--timeout", type=positive_float, default=1.0, metavar="S", help="wait this long for each response"
    )
    parser.add_argument(
        "--functional", action="store_true", help="send the request on the functional ID (single frames only)"
    )
    add_format_argument(parser)
    commands = parser.add_subparsers(
        dest="diag_command", required=True, metavar="COMMAND", help="the request (COMMAND --help for its options)"
    )
    session = commands.add_parser("session", help="DiagnosticSessionControl (0x10)")
    session.add_argument("name", choices=sorted(d.SESSIONS), help="the session to enter")
    commands.add_parser("tester-present", help="TesterPresent (0x3E): keep a session open")
    read = commands.add_parser("read-dtc", help="ReadDTCInformation: the DTCs whose status matches a mask")
    read.add_argument(
        "--mask",
        type=_mask,
        default=0x2F,
        metavar="M",
        help="status mask (default 0x2F: failed now, this cycle, pending, confirmed or since the clear)",
    )
    what = read.add_mutually_exclusive_group()
    what.add_argument("--count", action="store_true", help="only their number (sub-function 0x01)")
    what.add_argument("--supported", action="store_true", help="every DTC the ECU knows (0x0A)")
    snap = commands.add_parser("snapshot", help="a DTC's snapshot and extended data (0x19 0x04, 0x06)")
    snap.add_argument("dtc", type=_dtc, help="the DTC, e.g. C0035-31")
    clear = commands.add_parser("clear-dtc", help="ClearDiagnosticInformation (0x14)")
    clear.add_argument("dtc", type=_dtc, nargs="?", default=d.ALL_DTCS, help="one DTC (default: all)")
    did = commands.add_parser("read-did", help="ReadDataByIdentifier (0x22)")
    did.add_argument("dids", type=_did, nargs="+", metavar="DID", help="DIDs in hex, e.g. F190 D001")
    routine = commands.add_parser("routine", help="RoutineControl (0x31): the valve test of one wheel")
    routine.add_argument("action", choices=("start", "stop", "results"), help="what to do")
    routine.add_argument("--wheel", choices=d.WHEELS, default="FL", help="the wheel whose valves cycle")
    reset = commands.add_parser("reset", help="ECUReset (0x11)")
    reset.add_argument("kind", choices=sorted(d.RESETS), help="hard or soft")
    parser.set_defaults(func=run)


def ask(tester: Tester, args: argparse.Namespace) -> dict:
    """The request the command line names."""
    command = args.diag_command
    if command == "session":
        return tester.change_session(args.name)
    if command == "tester-present":
        return tester.tester_present()
    if command == "read-dtc":
        if args.count:
            return tester.count_dtcs(args.mask)
        return tester.supported_dtcs() if args.supported else tester.read_dtcs(args.mask)
    if command == "snapshot":
        return tester.snapshot(args.dtc)
    if command == "clear-dtc":
        return tester.clear_dtcs(args.dtc)
    if command == "read-did":
        return tester.read_dids(args.dids)
    if command == "routine":
        return tester.valve_test(args.action, d.WHEELS.index(args.wheel))
    return tester.reset(args.kind)


def format_text(result: dict) -> str:
    if "dtcs" in result:
        dtcs = result["dtcs"]
        rows = [f"{x['dtc']}  status {x['status']:#04x}  {' '.join(x['bits']) or '-'}  {x['text']}" for x in dtcs]
        return "\n".join(rows) if rows else "no DTC matches"
    if "snapshot" in result:
        lines = [f"{result['dtc']}  status {result['status']:#04x}  {' '.join(result['bits'])}  {result['text']}"]
        lines += [f"  {name}: {value}" for name, value in result["snapshot"].items()] or ["  no snapshot stored"]
        lines.append(f"  occurrences {result['occurrences']}, aging {result['aging']}")
        return "\n".join(lines)
    if all(isinstance(v, dict) and "value" in v for v in result.values()):
        return "\n".join(f"{k}  {v['name']}: {v['value']} {v['unit']}".rstrip() for k, v in result.items())
    return ", ".join(f"{k} {v}" for k, v in result.items())


def run(args: argparse.Namespace) -> int:
    ids = args.diag_ids or ServiceConfig.diag_ids
    try:
        bus = open_bus(bus_spec(args), filters=[ids[1]])
    except BusError as exc:
        raise CliError(str(exc)) from None
    try:
        tester = Tester(bus, ids, args.timeout, args.functional)
        with tester.session():
            result = ask(tester, args)
    except DiagError as exc:
        print(f"abs-hil diag: {exc}", file=sys.stderr)
        return 1
    finally:
        bus.shutdown()
    if args.format == "json":
        print_json(result)
    else:
        print(format_text(result))
    return 0
