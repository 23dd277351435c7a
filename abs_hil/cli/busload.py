"""``abs-hil busload``: the bus load of the DBC at a control rate (classic CAN)."""

from __future__ import annotations

import argparse

from abs_hil.cli.common import positive_float, print_json
from abs_hil.cli.nodes import add_dbc_argument, load_codec
from abs_hil.codec import COMMAND_MESSAGES

#: The control-cycle messages carry GenMsgCycleTime = this; they follow --rate.
CONTROL_CYCLE_MS = 1


def frame_bits(dlc: int, worst_case: bool) -> int:
    """Bits on the wire of a classic frame with an 11-bit ID, interframe space included:
    47 + 8 DLC, plus up to floor((34 + 8 DLC - 1) / 4) stuff bits in the worst case."""
    stuff = (34 + 8 * dlc - 1) // 4 if worst_case else 0
    return 47 + 8 * dlc + stuff


def bus_load(db, rate_hz: float, bitrate: float) -> dict:
    """Per-message and total load [%] of the DBC's cyclic messages. The command messages
    are alternatives (a controller outputs torque or valve modes): only the first counts."""
    rows = []
    for msg in sorted(db.messages, key=lambda m: m.frame_id):
        cycle = msg.cycle_time
        if not cycle or (msg.name in COMMAND_MESSAGES and msg.name != COMMAND_MESSAGES[0]):
            continue
        per_s = rate_hz if cycle == CONTROL_CYCLE_MS else 1000.0 / cycle
        rows.append(
            {
                "message": msg.name,
                "id": f"0x{msg.frame_id:03X}",
                "cycle_ms": round(1000.0 / per_s, 3),
                "frames_per_s": per_s,
                "load_worst_pct": round(100.0 * per_s * frame_bits(msg.length, True) / bitrate, 2),
                "load_nominal_pct": round(100.0 * per_s * frame_bits(msg.length, False) / bitrate, 2),
            }
        )
    return {
        "rate_hz": rate_hz,
        "bitrate": bitrate,
        "messages": rows,
        "total_worst_pct": round(sum(r["load_worst_pct"] for r in rows), 2),
        "total_nominal_pct": round(sum(r["load_nominal_pct"] for r in rows), 2),
    }


def add_subparser(sub: argparse._SubParsersAction) -> None:
    parser = sub.add_parser(
        "busload",
        help="print the DBC's bus load at a control rate",
        description="Bus load of the contract's cyclic messages on classic CAN, worst-case "
        "bit stuffing and without stuffing. Event messages are not counted.",
    )
    add_dbc_argument(parser)
    parser.add_argument("--rate", type=positive_float, default=1000.0, metavar="HZ", help="control rate (default 1000)")
    parser.add_argument("--bitrate", type=positive_float, default=1_000_000.0, metavar="BIT/S")
    parser.add_argument("--format", choices=("text", "json"), default="text")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    report = bus_load(load_codec(args.dbc).db, args.rate, args.bitrate)
    if args.format == "json":
        print_json(report)
        return 0
    print(f"bus load at {args.rate:g} Hz control rate, {args.bitrate / 1e6:g} Mbit/s classic CAN")
    print(f"{'message':20} {'id':>5} {'cycle ms':>8} {'frames/s':>9} {'worst %':>8} {'nominal %':>9}")
    for r in report["messages"]:
        print(
            f"{r['message']:20} {r['id']:>5} {r['cycle_ms']:8g} {r['frames_per_s']:9g} "
            f"{r['load_worst_pct']:8.2f} {r['load_nominal_pct']:9.2f}"
        )
    print(f"{'total':20} {'':>5} {'':>8} {'':>9} {report['total_worst_pct']:8.2f} {report['total_nominal_pct']:9.2f}")
    return 0
