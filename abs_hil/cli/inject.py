"""``abs-hil inject``: a fault-injecting gateway between two buses, or a third node on one
bus sending bad frames (``--on``), for fault campaigns."""

from __future__ import annotations

import argparse
import sys
import threading

from abs_hil.cli.common import CliError, add_format_argument, non_negative_float, positive_float, print_json
from abs_hil.cli.nodes import bus_side, load_codec, stop_on_signals
from abs_hil.contract.busload import frame_bits
from abs_hil.nodes.bus import BusError, add_bus_arguments, open_bus
from abs_hil.tools.inject import FaultSpec, Gateway
from abs_hil.tools.intruder import KINDS, Intruder


def add_subparser(sub: argparse._SubParsersAction) -> None:
    parser = sub.add_parser(
        "inject",
        help="fault-injecting gateway between two buses, or a third node sending bad frames",
        description="With --a and --b: forward every frame between bus A and bus B, dropping, "
        "delaying, duplicating, reordering or corrupting frames on the way (seeded, "
        "repeatable); put the plant on one side and the controller on the other. "
        "With --on: be a third node on one bus that sends foreign, bad-CRC, wrong-DLC, "
        "out-of-range or replayed frames.",
    )
    # two udp_multicast sides need different ports (--b-bus-kwargs port=43114): python-can binds
    # every group's socket to one port on all addresses, so on Linux two groups on one port are one bus
    add_bus_arguments(parser, "a", "gateway side A (--a-iface vcan0, or --a-interface/--a-channel)")
    add_bus_arguments(parser, "b", "gateway side B")
    parser.add_argument(
        "--direction",
        choices=("both", "a2b", "b2a"),
        default="both",
        help="which direction the faults apply to (the other is forwarded clean)",
    )
    parser.add_argument("--drop", type=float, default=0.0, metavar="P", help="drop a frame with probability P")
    parser.add_argument("--burst", type=float, default=0.0, metavar="MS", help="drop every frame for MS milliseconds")
    parser.add_argument(
        "--burst-at",
        type=float,
        default=1.0,
        metavar="S",
        help="when the burst starts, after the first frame from --a (default 1 s)",
    )
    parser.add_argument("--delay", type=float, default=0.0, metavar="MS", help="delay every frame by MS milliseconds")
    parser.add_argument("--jitter", type=float, default=0.0, metavar="MS", help="plus a uniform 0..MS ms delay")
    parser.add_argument(
        "--duplicate", type=float, default=0.0, metavar="P", help="send a frame twice with probability P"
    )
    parser.add_argument("--reorder", type=float, default=0.0, metavar="P", help="swap a frame with the next one")
    parser.add_argument("--corrupt", type=float, default=0.0, metavar="P", help="flip one bit of a frame")
    parser.add_argument(
        "--seed", type=int, default=0, help="random seed: the same seed does the same to the same traffic (default 0)"
    )
    add_bus_arguments(parser, "on", "third-node mode: the bus to send bad frames on")
    parser.add_argument("--send", choices=KINDS, help="third-node mode: what to send")
    parser.add_argument(
        "--messages",
        default="",
        metavar="NAMES",
        help="third-node mode: the contract's messages to use, comma-separated (not for foreign); "
        "gateway mode: the faults hit only these messages, the rest pass clean",
    )
    parser.add_argument(
        "--rate", type=positive_float, default=1000.0, metavar="HZ", help="third-node mode: frames per second"
    )
    parser.add_argument(
        "--bitrate",
        type=positive_float,
        default=1_000_000.0,
        metavar="BIT/S",
        help="third-node mode: never send faster than a wire of this bitrate carries; a node that "
        "fell behind its rate catches up at that speed (default 1000000)",
    )
    parser.add_argument(
        "--replay-delay", type=float, default=20.0, metavar="MS", help="replay: resend each frame this much later"
    )
    parser.add_argument("--dbc", metavar="PATH", help="bus contract (default: the shipped dbc/abs_hil.dbc)")
    parser.add_argument("--duration", type=positive_float, metavar="S", help="stop after this many seconds")
    parser.add_argument(
        "--at",
        type=non_negative_float,
        metavar="S",
        help="third-node mode: wait for the next run's start on the bus (a RunControl start), then "
        "send from S seconds into it (--duration counts from there); default: at once",
    )
    add_format_argument(parser)
    parser.set_defaults(func=run)


def fault_spec(args: argparse.Namespace, seed_offset: int, only_ids: frozenset[int] = frozenset()) -> FaultSpec:
    return FaultSpec(
        drop=args.drop,
        burst_s=args.burst / 1000.0,
        burst_at_s=args.burst_at,
        delay_s=args.delay / 1000.0,
        jitter_s=args.jitter / 1000.0,
        duplicate=args.duplicate,
        reorder=args.reorder,
        corrupt=args.corrupt,
        seed=args.seed + seed_offset,
        only_ids=only_ids,
    )


def message_ids(args: argparse.Namespace) -> frozenset[int]:
    """The IDs of ``--messages`` (empty: none named), by the contract's names."""
    names = [n for n in args.messages.split(",") if n]
    if not names:
        return frozenset()
    codec = load_codec(args.dbc)
    known = {m.name: m.frame_id for m in codec.db.messages}
    unknown = [n for n in names if n not in known]
    if unknown:
        raise CliError(f"--messages: no message {unknown[0]!r} in the DBC")
    return frozenset(known[n] for n in names)


def run(args: argparse.Namespace) -> int:
    args.a, args.b, args.on = bus_side(args, "a"), bus_side(args, "b"), bus_side(args, "on")
    if args.on is not None:
        if args.a or args.b or not args.send:
            raise CliError("--on-... (a third node) takes --send, not --a-.../--b-...")
        return run_intruder(args)
    if not (args.a and args.b):
        raise CliError("give both sides, --a-... and --b-... (a gateway), or --on-... and --send (a third node)")
    if args.at is not None:
        raise CliError("--at is for a third node (--on-... --send KIND)")
    only = message_ids(args)
    faulty, clean = fault_spec(args, 0, only), FaultSpec()
    try:
        faulty.check()
    except ValueError as exc:
        raise CliError(str(exc)) from None
    a2b = faulty if args.direction in ("both", "a2b") else clean
    b2a = fault_spec(args, 1, only) if args.direction in ("both", "b2a") else clean
    try:
        bus_a = open_bus(args.a)
        try:
            bus_b = open_bus(args.b)
        except BusError:
            bus_a.shutdown()
            raise
    except BusError as exc:
        raise CliError(str(exc)) from None
    gateway = Gateway(bus_a, bus_b, a2b, b2a)
    try:
        with stop_on_signals() as stop:
            if args.duration:
                threading.Timer(args.duration, stop.set).start()
            print(
                f"abs-hil inject: {args.a.describe()} <-> {args.b.describe()}, injecting (Ctrl-C to stop)",
                file=sys.stderr,
                flush=True,
            )
            gateway.run(stop)
    finally:
        bus_a.shutdown()
        bus_b.shutdown()
    summary = gateway.summary()
    if args.format == "json":
        print_json(summary)
    else:
        for name in ("a_to_b", "b_to_a"):
            counts = ", ".join(f"{k} {v}" for k, v in sorted(summary[name].items()))
            print(f"{name}: {counts}")
    return 0


def run_intruder(args: argparse.Namespace) -> int:
    codec = load_codec(args.dbc)
    messages = tuple(n for n in args.messages.split(",") if n)
    wire_max = args.bitrate / frame_bits(8, False)
    if args.rate > wire_max:
        raise CliError(f"--rate {args.rate:g} is more than a {args.bitrate:.0f} bit/s wire carries ({wire_max:.0f}/s)")
    try:
        bus = open_bus(args.on)
    except BusError as exc:
        raise CliError(str(exc)) from None
    try:
        intruder = Intruder(
            bus, codec, args.send, messages, args.rate, args.seed, args.replay_delay / 1000.0, args.bitrate
        )
    except ValueError as exc:
        bus.shutdown()
        raise CliError(str(exc)) from None
    try:
        with stop_on_signals() as stop:
            when = "" if args.at is None else f" from {args.at:g} s into the next run"
            print(
                f"abs-hil inject: {args.send} frames on {args.on.describe()}{when} (Ctrl-C to stop)",
                file=sys.stderr,
                flush=True,
            )
            intruder.run(stop, args.duration, args.at)
    finally:
        bus.shutdown()
    summary = intruder.summary()
    if args.format == "json":
        print_json(summary)
    else:
        sent = ", ".join(f"{k} {v}" for k, v in summary["sent"].items())
        print(f"{summary['kind']}: {summary['sent_total']} frames ({summary['frames_per_s']:g}/s): {sent}")
    return 0
