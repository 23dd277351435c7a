"""``abs-hil decode``: a log's DBC-decoded signals as one time-aligned table."""

from __future__ import annotations

import argparse
import csv
import fnmatch
import sys
from contextlib import nullcontext

from abs_hil.cli.common import CliError, writable_file
from abs_hil.cli.nodes import add_dbc_argument, load_codec
from abs_hil.nodes.logs import LogError, ReadStatus, read_frames


def add_subparser(sub: argparse._SubParsersAction) -> None:
    parser = sub.add_parser(
        "decode",
        help="decode a log into a table of signals",
        description="Decode a log (written by abs-hil, by candump -l, or Vector .asc/.blf) "
        "into CSV: one row per frame of the contract, one column per signal, "
        "each holding its latest value; frames failing E2E are marked in the "
        "e2e column and change no value. Frames of other IDs are counted and "
        "skipped. A damaged log is decoded up to the damage.",
    )
    parser.add_argument("log", help="log file (.blf .asc .log .csv, .gz)")
    parser.add_argument(
        "--signals",
        action="append",
        metavar="GLOB",
        help="only signals matching GLOB, e.g. 'Wheel*' or 'VehicleReference.*' (repeatable)",
    )
    parser.add_argument(
        "-o", "--output", type=writable_file, metavar="CSV", help="write here instead of standard output"
    )
    parser.add_argument("--strict", action="store_true", help="exit 1 if the log is damaged")
    add_dbc_argument(parser)
    parser.set_defaults(func=run)


def select_columns(db, patterns: list[str] | None) -> list[tuple[str, str]]:
    """(message, signal) pairs in ID order whose name or Message.Signal matches a pattern."""
    out = []
    for msg in sorted(db.messages, key=lambda m: m.frame_id):
        for sig in msg.signals:
            full = f"{msg.name}.{sig.name}"
            if not patterns or any(fnmatch.fnmatchcase(full, p) or fnmatch.fnmatchcase(sig.name, p) for p in patterns):
                out.append((msg.name, sig.name))
    return out


def run(args: argparse.Namespace) -> int:
    codec = load_codec(args.dbc)
    columns = select_columns(codec.db, args.signals)
    if not columns:
        raise CliError(f"no signal matches {', '.join(args.signals)}")
    index = {col: i for i, col in enumerate(columns)}
    values: list[float | str] = [""] * len(columns)
    status = ReadStatus()
    rows = 0
    try:
        with open(args.output, "w", newline="", encoding="utf-8") if args.output else nullcontext(sys.stdout) as fh:
            writer = csv.writer(fh)
            writer.writerow(["timestamp_s", "message", "e2e", *(f"{m}.{s}" for m, s in columns)])
            for frame in read_frames(args.log, status):
                name = codec.name_of(frame.arbitration_id) if not frame.is_extended_id else None
                if name is None:
                    codec.foreign += 1
                    continue
                d = codec.decode(frame)
                mark = "" if d is not None else codec.last_rejection
                if d is not None:
                    for sig, value in d.signals.items():
                        i = index.get((name, sig))
                        if i is not None:
                            values[i] = value
                writer.writerow([f"{frame.timestamp:.6f}", name, mark, *values])
                rows += 1
    except LogError as exc:
        raise CliError(str(exc)) from None
    except OSError as exc:
        raise CliError(f"{args.output}: cannot write: {exc.strerror or exc}") from None
    rejected = ", ".join(f"{k} {v}" for k, v in sorted(codec.rejections.items())) or "none"
    print(
        f"{args.log}: {status.frames} frames read, {rows} rows, E2E rejections: {rejected}, "
        f"other IDs skipped: {codec.foreign}",
        file=sys.stderr,
    )
    if status.error:
        print(f"{args.log}: {status.error}", file=sys.stderr)
        return 1 if args.strict else 0
    return 0
