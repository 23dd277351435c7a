"""``abs-hil replay``: put a log's frames back on a bus with their original timing."""

from __future__ import annotations

import argparse
import os
import sys
import time

import can

from abs_hil.bus import BusError, add_bus_arguments, open_bus
from abs_hil.cli.common import CliError, add_format_argument, positive_float, print_json
from abs_hil.cli.nodes import add_dbc_argument, bus_spec, load_codec, stop_on_signals
from abs_hil.logs import LogError, ReadStatus, read_frames
from abs_hil.stats import Histogram

#: Spin (yielding the CPU) rather than sleep for the last stretch before each deadline.
SPIN_S = 0.0001
SENDERS = {"plant": "PlantEmulator", "controller": "AbsController"}


def add_subparser(sub: argparse._SubParsersAction) -> None:
    parser = sub.add_parser(
        "replay",
        help="replay a log onto a bus with its original timing",
        description="Send a log's frames at their recorded times (absolute deadlines, no "
        "drift), e.g. a recorded plant's sensor stream to a new controller.",
    )
    parser.add_argument("log", help="log file (.blf .asc .log .csv, .gz)")
    add_bus_arguments(parser)
    parser.add_argument("--speed", type=positive_float, default=1.0, help="time scale: 2.0 plays twice as fast")
    parser.add_argument("--loop", type=int, default=1, metavar="N", help="play the log N times")
    parser.add_argument("--only", metavar="WHO", help="'plant', 'controller' (by DBC sender) or IDs like 0x100,0x101")
    parser.add_argument("--start", type=float, default=0.0, metavar="S", help="from S seconds into the log")
    parser.add_argument("--end", type=float, metavar="S", help="up to S seconds into the log")
    add_dbc_argument(parser)
    add_format_argument(parser)
    parser.set_defaults(func=run)


def id_filter(codec, only: str | None) -> set[int] | None:
    """The IDs to replay, or None for all."""
    if not only:
        return None
    if only in SENDERS:
        return {m.frame_id for m in codec.db.messages if SENDERS[only] in m.senders}
    try:
        return {int(part, 0) for part in only.split(",")}
    except ValueError:
        raise CliError(f"--only expects plant, controller or IDs like 0x100,0x101, not {only!r}") from None


def run(args: argparse.Namespace) -> int:
    if args.loop < 1:
        raise CliError("--loop must be at least 1")
    codec = load_codec(args.dbc)
    ids = id_filter(codec, args.only)
    spec = bus_spec(args)
    try:
        bus = open_bus(spec)
    except BusError as exc:
        raise CliError(str(exc)) from None
    error = Histogram(limit_s=1.0)
    sent = send_errors = 0
    status = ReadStatus()
    try:
        with stop_on_signals() as stop:
            t0 = time.perf_counter()
            offset = 0.0
            for _ in range(args.loop):
                first = last = None
                status = ReadStatus()
                for frame in read_frames(args.log, status):
                    if stop.is_set():
                        break
                    if first is None:
                        first = frame.timestamp
                    rel = frame.timestamp - first
                    if rel < args.start or (args.end is not None and rel > args.end):
                        continue
                    if ids is not None and frame.arbitration_id not in ids:
                        continue
                    last = rel
                    deadline = t0 + (offset + rel - args.start) / args.speed
                    while (remaining := deadline - time.perf_counter()) > SPIN_S:
                        time.sleep(remaining - SPIN_S)
                    while time.perf_counter() < deadline:
                        os.sched_yield()  # let the nodes under test run while we wait
                    try:
                        bus.send(
                            can.Message(
                                arbitration_id=frame.arbitration_id,
                                data=frame.data,
                                is_extended_id=frame.is_extended_id,
                                dlc=frame.dlc,
                            )
                        )
                        sent += 1
                    except can.CanError:
                        send_errors += 1
                    error.add(time.perf_counter() - deadline)
                if last is not None:
                    offset += last - args.start + 0.001
    except LogError as exc:
        raise CliError(str(exc)) from None
    finally:
        bus.shutdown()
    summary = {
        "log": args.log,
        "frames_sent": sent,
        "send_errors": send_errors,
        "loops": args.loop,
        "speed": args.speed,
        "timing_error": error.summary_us(),
        "stopped_early": status.error,
    }
    if args.format == "json":
        print_json(summary)
    else:
        e = summary["timing_error"]
        text = f"{args.log}: {sent} frames sent ({send_errors} send errors) over {args.loop} loop(s) at {args.speed:g}x"
        if e["count"]:
            text += f"; timing error p50 {e['p50_us']:.0f} us, p99 {e['p99_us']:.0f} us, max {e['max_us']:.0f} us"
        print(text)
    if status.error:
        print(f"{args.log}: {status.error}", file=sys.stderr)
    return 0
