"""``abs-hil replay``: put a log's frames back on a bus with their original timing."""

from __future__ import annotations

import argparse
import os
import sys
import time
from collections.abc import Callable, Iterable, Iterator

import can

from abs_hil.cli.common import (
    CliError,
    add_format_argument,
    non_negative_float,
    positive_float,
    positive_int,
    print_json,
)
from abs_hil.cli.nodes import add_dbc_argument, bus_spec, load_codec, stop_on_signals
from abs_hil.nodes.bus import BusError, add_bus_arguments, open_bus
from abs_hil.nodes.logs import LogError, ReadStatus, read_frames
from abs_hil.nodes.stats import Histogram

#: Spin (yielding the CPU) rather than sleep for the last stretch before each deadline.
SPIN_S = 0.0001
#: The DBC senders a node stands for: the plant node also sends the test manager's RunControl.
SENDERS = {"plant": ("PlantEmulator", "TestManager"), "controller": ("AbsController",)}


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
    parser.add_argument("--loop", type=positive_int, default=1, metavar="N", help="play the log N times")
    parser.add_argument(
        "--only",
        metavar="WHO",
        help="'plant' (its frames and RunControl), 'controller' (by DBC sender) or IDs like 0x100,0x101",
    )
    parser.add_argument(
        "--start", type=non_negative_float, default=0.0, metavar="S", help="from S seconds into the log"
    )
    parser.add_argument("--end", type=non_negative_float, metavar="S", help="up to S seconds into the log")
    parser.add_argument(
        "--max-lag",
        type=positive_float,
        default=2.0,
        metavar="MS",
        help="exit 1 if the frames went out later than their time by more than this at the median (default 2 ms): "
        "a replay that cannot keep up does not reproduce the log's timing",
    )
    add_dbc_argument(parser)
    add_format_argument(parser)
    parser.set_defaults(func=run)


def id_filter(codec, only: str | None) -> set[int] | None:
    """The IDs to replay, or None for all."""
    if not only:
        return None
    if only in SENDERS:
        return {m.frame_id for m in codec.db.messages if set(SENDERS[only]) & set(m.senders)}
    try:
        return {int(part, 0) for part in only.split(",")}
    except ValueError:
        raise CliError(f"--only expects plant, controller or IDs like 0x100,0x101, not {only!r}") from None


def schedule(
    frames: Iterable[can.Message],
    start_s: float,
    end_s: float | None,
    speed: float,
    ids: set[int] | None,
    not_before: float,
    clock: Callable[[], float] = time.perf_counter,
) -> Iterator[tuple[can.Message, float]]:
    """One pass over a log: each frame to send, with its deadline on ``clock``. The pass's clock
    starts at its first frame to send (not while frames before ``start_s`` are read, which
    would send the first ones late, in a burst), and never before ``not_before``."""
    first = anchor = rel0 = None
    for frame in frames:
        if first is None:
            first = frame.timestamp
        rel = frame.timestamp - first
        if end_s is not None and rel > end_s:
            return
        if rel < start_s or (ids is not None and frame.arbitration_id not in ids):
            continue
        if anchor is None:
            anchor, rel0 = max(clock(), not_before), rel
        yield frame, anchor + (rel - rel0) / speed


def run(args: argparse.Namespace) -> int:
    if args.end is not None and args.end <= args.start:
        raise CliError(f"--end {args.end:g} must be after --start {args.start:g}")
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
            not_before = 0.0  # a loop begins a millisecond after the last one's last frame
            for _ in range(args.loop):
                status = ReadStatus()
                frames = read_frames(args.log, status)
                for frame, deadline in schedule(frames, args.start, args.end, args.speed, ids, not_before):
                    if stop.is_set():
                        break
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
                    not_before = deadline + 0.001 / args.speed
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
    lag_ms = (summary["timing_error"].get("p50_us") or 0.0) / 1000.0
    summary["fell_behind"] = lag_ms > args.max_lag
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
    if not sent:
        print(f"{args.log}: no frame sent: none within --start/--end and --only", file=sys.stderr)
        return 1
    if summary["fell_behind"]:
        print(
            f"{args.log}: the replay fell behind the log: its frames went out {lag_ms:.2f} ms late at the median "
            f"(--max-lag {args.max_lag:g} ms); try a lower --speed, or a less loaded host",
            file=sys.stderr,
        )
        return 1
    return 0
