"""``abs-hil echo``: the transport's own limit, with a control cycle's frames and nothing else."""

from __future__ import annotations

import argparse
import threading

from abs_hil.cli.common import CliError, add_format_argument, positive_float, print_json
from abs_hil.cli.nodes import add_dbc_argument, add_spin_argument, bus_spec, load_codec, stop_on_signals
from abs_hil.contract.codec import Codec
from abs_hil.nodes.bus import BusError, BusSpec, add_bus_arguments, open_bus
from abs_hil.nodes.controller_node import ServiceConfig, controller_listens
from abs_hil.tools.echo import EchoConfig, EchoController, run_echo_controller, run_echo_plant


def add_subparser(sub: argparse._SubParsersAction) -> None:
    parser = sub.add_parser(
        "echo",
        help="measure the bus's own round trip with a control cycle's frames (the floor under the loop)",
        description="A minimal python-can echo: 'plant' publishes one sensor cycle's frames at --rate "
        "and counts the cycles whose answer did not arrive in time; 'controller' answers each cycle "
        "with one command frame and does nothing else; 'both' runs the two in one process on one "
        "channel (for the virtual bus), as 'abs-hil run' runs the nodes there. They measure what "
        "the nodes measure (latency from the sensor frame's receive time to the answer; missed "
        "cycles), so 'abs-hil bench' can give "
        "the real loop's figures as ratios to these.",
    )
    parser.add_argument("role", choices=("plant", "controller", "both"), help="which side to run")
    add_bus_arguments(parser)
    add_dbc_argument(parser)
    parser.add_argument("--rate", type=positive_float, default=1000.0, metavar="HZ", help="cycle rate (default 1000)")
    parser.add_argument(
        "--seconds", type=positive_float, default=10.0, metavar="S", help="plant: how long to publish (default 10)"
    )
    parser.add_argument(
        "--mode",
        choices=("realtime", "lockstep"),
        default="realtime",
        help="plant: publish on the clock (default), or each cycle as soon as the last one is answered; "
        "controller: with lockstep, poll for --spin after each answer (the controller node's way with a "
        "lockstep plant)",
    )
    add_spin_argument(parser)
    add_format_argument(parser)
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    codec = load_codec(args.dbc)
    spec = bus_spec(args)
    lockstep = args.mode == "lockstep"
    cfg = EchoConfig(rate_hz=args.rate, seconds=args.seconds, spin_s=args.spin * 1e-6, lockstep=lockstep)
    try:
        with stop_on_signals() as stop:
            if args.role == "both":
                # one interpreter lock: a side that polled would starve the other
                cfg = EchoConfig(rate_hz=args.rate, seconds=args.seconds, spin_s=0.0, lockstep=lockstep)
                result = _both(spec, codec, cfg, stop)
            else:
                with open_bus(spec, None if args.role == "plant" else controller_ids(codec)) as bus:
                    if args.role == "plant":
                        result = {"plant": run_echo_plant(bus, codec, cfg, stop)}
                    else:
                        poll_after_s = cfg.spin_s if lockstep else 0.0
                        result = {"controller": run_echo_controller(bus, codec, stop, poll_after_s=poll_after_s)}
    except BusError as exc:
        raise CliError(str(exc)) from None
    result = {"transport": spec.describe(), "rate_hz": args.rate, **result}
    if args.format == "json":
        print_json(result)
    else:
        for side in ("plant", "controller"):
            if side in result:
                print(f"echo {side}: " + ", ".join(f"{k} {v}" for k, v in result[side].items()))
    return 0


def _both(spec: BusSpec, codec: Codec, cfg: EchoConfig, stop: threading.Event) -> dict:
    """Both sides in this process, laid out as ``abs-hil run`` lays out the nodes: in
    lockstep taking turns in one thread, in realtime the controller in a thread of its own."""
    plant_bus, controller_bus = open_bus(spec), open_bus(spec, controller_ids(codec))
    out: dict = {}
    try:
        if cfg.lockstep:
            echo = EchoController(controller_bus, codec)
            plant_bus.idle = echo.poll
            out["plant"] = run_echo_plant(plant_bus, codec, cfg, stop)
            out["controller"] = echo.summary()
            return out
        done = threading.Event()
        answerer = threading.Thread(
            target=lambda: out.__setitem__("controller", run_echo_controller(controller_bus, codec, done)), daemon=True
        )
        answerer.start()
        try:
            out["plant"] = run_echo_plant(plant_bus, codec, cfg, stop)
        finally:
            done.set()
            answerer.join(5.0)
    finally:
        plant_bus.shutdown()
        controller_bus.shutdown()
    return out


def controller_ids(codec: Codec) -> list[int]:
    """The echo controller's receive filters: the controller node's (the same frames reach it)."""
    return [codec.frame_id(name) for name in controller_listens(ServiceConfig())]
