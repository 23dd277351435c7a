"""``abs-hil controller``: the ABS controller as a long-running service on a CAN bus."""

from __future__ import annotations

import argparse
import sys

from abs_hil.cli.common import (
    add_controller_arguments,
    add_format_argument,
    add_set_argument,
    print_json,
    scenario_from,
    secoc_lines,
    supervisor_text,
)
from abs_hil.cli.nodes import (
    add_controller_node_arguments,
    add_dbc_argument,
    add_realtime_arguments,
    add_secoc_arguments,
    apply_realtime,
    bus_spec,
    check_secoc,
    load_codec,
    open_node_bus,
    service_config,
    stop_on_signals,
)
from abs_hil.controllers import gains_label
from abs_hil.core.actuators import ACTUATORS
from abs_hil.nodes.bus import add_bus_arguments
from abs_hil.nodes.controller_node import ControllerService, controller_listens


def add_subparser(sub: argparse._SubParsersAction) -> None:
    parser = sub.add_parser(
        "controller",
        help="run the ABS controller service on a CAN bus",
        description="Serve brake commands for every sensor cycle on the bus until "
        "SIGINT/SIGTERM, run after run; then print a summary.",
    )
    add_bus_arguments(parser)
    add_controller_arguments(parser)
    parser.add_argument(
        "--scenario",
        default="high_mu",
        help="take the default gains and nominal vehicle from this scenario (default high_mu)",
    )
    add_set_argument(parser)
    parser.add_argument(
        "--actuator",
        choices=sorted(ACTUATORS),
        default="ideal",
        help="the brake actuator its commands drive, as its own model knows it: a lag actuator's "
        "torque is modelled from the commands, not taken as commanded (default ideal)",
    )
    add_controller_node_arguments(parser)
    add_realtime_arguments(parser)
    add_dbc_argument(parser)
    add_secoc_arguments(parser)
    add_format_argument(parser)
    parser.set_defaults(func=run)


def format_text(summary: dict) -> str:
    lat = summary["latency"]
    rej = ", ".join(f"{k} {v}" for k, v in summary["rejections"].items() if v) or "none"
    lines = [
        f"controller {summary['algo']}{gains_label(summary['gains'])}: "
        f"{summary['cycles']} cycles of {summary['control_period_s'] * 1000:g} ms over {summary['runs_started']} "
        f"run(s), state {summary['state']}",
        f"  rejected frames   {summary['rejected_total']} ({rej}); incomplete cycles "
        f"{summary['incomplete_cycles']}, held frames {summary['held_frames']}; "
        f"foreign senders on our IDs {summary['foreign_sender_on_command_ids']}",
        f"  passive episodes  {summary['passive_episodes']}",
        *secoc_lines(summary.get("secoc")),
        f"  supervisor        {supervisor_text(summary['supervisor'])} (the last run)",
    ]
    errors, refused_by = summary.get("user_code_errors") or {}, summary.get("commands_refused") or {}
    if errors or refused_by:  # the law's own code failed
        raised = ", ".join(f"{k} {v}" for k, v in errors.items()) or "none"
        refused = ", ".join(f"{k} {v}" for k, v in refused_by.items()) or "none"
        lines.append(f"  the law's code    raised: {raised}; commands refused: {refused} (never sent)")
    if lat["count"]:
        lines.append(
            f"  latency rx->tx    p50 {lat['p50_us']:.0f} us, p99 {lat['p99_us']:.0f} us, "
            f"max {lat['max_us']:.0f} us over {lat['count']} cycles"
        )
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    cfg = service_config(args, scenario_from(args))
    spec = bus_spec(args)
    codec = load_codec(args.dbc)
    check_secoc(args, codec)
    apply_realtime(args, "controller")
    bus = open_node_bus(spec, codec, controller_listens(cfg), cfg.diag_ids[::2])
    # to the end: a second stop request (the run's, as this one ends) costs no summary
    with stop_on_signals() as stop:
        try:
            service = ControllerService(bus, cfg, codec)

            def ready() -> None:
                print(
                    f"abs-hil controller: {cfg.algo} on {spec.describe()}, serving (Ctrl-C to stop)",
                    file=sys.stderr,
                    flush=True,
                )

            service.serve(stop, ready)
        finally:
            bus.shutdown()
        summary = service.summary()
        if args.format == "json":
            print_json(summary)
        else:
            print(format_text(summary))
        return 0
