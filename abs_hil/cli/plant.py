"""``abs-hil plant``: the plant emulator as a CAN node, one stop per invocation."""

from __future__ import annotations

import argparse
import sys

from abs_hil.bus import add_bus_arguments
from abs_hil.cli.common import add_plant_arguments, print_json, scenario_from
from abs_hil.cli.nodes import (
    add_dbc_argument,
    add_plant_node_arguments,
    add_realtime_arguments,
    apply_realtime,
    bus_spec,
    load_codec,
    open_node_bus,
    plant_config,
    stop_on_signals,
)
from abs_hil.cli.simulate import format_text
from abs_hil.series import write_csv
from plant_emulator.process import LISTEN, PlantNode


def add_subparser(sub: argparse._SubParsersAction) -> None:
    parser = sub.add_parser(
        "plant",
        help="run the plant emulator on a CAN bus",
        description="Simulate the vehicle through one stop on the bus, publishing sensor "
        "frames each cycle and applying the controller's commands.",
    )
    add_bus_arguments(parser)
    add_plant_arguments(parser)
    add_plant_node_arguments(parser)
    add_realtime_arguments(parser)
    add_dbc_argument(parser)
    parser.add_argument("--out", metavar="CSV", help="write the time series (one row per cycle)")
    parser.add_argument("--format", choices=("text", "json"), default="text")
    parser.set_defaults(func=run)


def plant_text(plant: dict) -> str:
    lost = plant["abs_lost_at_s"]
    lines = [
        f"  plant             {plant['mode']} at {plant['rate_hz']:g} Hz, {plant['steps']} steps; "
        f"missing commands {plant['missing_commands']} (stale {plant['stale_commands']}), "
        f"late steps {plant['late_steps']} (overran a cycle {plant['overruns']}, slipped {plant['slipped_s']:g} s), "
        f"rejected frames {plant['rejected_total']}"
    ]
    if lost is not None:
        regained = plant["abs_regained_at_s"]
        lines.append(
            f"  ABS LOST          at t = {lost:.3f} s (base braking for {plant['base_braking_cycles']} cycles"
            + (f", regained at t = {regained:.3f} s)" if regained is not None else ")")
        )
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    scenario = scenario_from(args)
    spec = bus_spec(args)
    cfg = plant_config(args)
    codec = load_codec(args.dbc)
    apply_realtime(args, "plant")
    bus = open_node_bus(spec, codec, LISTEN)
    try:
        node = PlantNode(bus, scenario, cfg, codec)
        with stop_on_signals() as stop:
            print(f"abs-hil plant: {scenario.name} ({cfg.mode}) on {spec.describe()}", file=sys.stderr, flush=True)
            result = node.run(stop)
    finally:
        bus.shutdown()
    if args.out:
        write_csv(result.series, args.out)
    summary = result.summary()
    if args.format == "json":
        print_json(summary)
    else:
        print(format_text(summary) + "\n" + plant_text(summary["plant"]))
    return 0
