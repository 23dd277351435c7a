"""``abs-hil run``: plant and controller on one bus through one stop; the README's main job."""

from __future__ import annotations

import argparse
import time
from dataclasses import replace
from pathlib import Path

from abs_hil.cli.common import (
    CliError,
    add_controller_arguments,
    add_format_argument,
    add_plant_arguments,
    print_json,
    scenario_from,
    writable_file,
)
from abs_hil.cli.controller import format_text as controller_text
from abs_hil.cli.nodes import (
    add_controller_node_arguments,
    add_dbc_argument,
    add_plant_node_arguments,
    add_secoc_arguments,
    add_spin_argument,
    bus_spec,
    check_secoc,
    load_codec,
    plant_config,
    service_config,
    stop_on_signals,
)
from abs_hil.cli.plant import plant_text
from abs_hil.cli.simulate import format_text
from abs_hil.controllers import TORQUE_ON_HYDRAULIC, gains_for, label, torque_on_hydraulic
from abs_hil.nodes.bus import BusError, add_bus_arguments
from abs_hil.nodes.logs import LogError
from abs_hil.tools.runner import NodeFailed, run_in_process, run_in_processes


def add_subparser(sub: argparse._SubParsersAction) -> None:
    parser = sub.add_parser(
        "run",
        help="run plant and controller on a bus through one stop",
        description="Start the plant emulator and the controller service on one bus "
        "(as threads on the in-process virtual bus, the default; as separate "
        "processes on any other), run one stop and print its KPIs.",
    )
    add_bus_arguments(parser)
    add_plant_arguments(parser)
    add_controller_arguments(parser)
    add_plant_node_arguments(parser)
    add_controller_node_arguments(parser)
    add_dbc_argument(parser)
    add_secoc_arguments(parser)
    parser.add_argument(
        "--log",
        type=writable_file,
        metavar="PATH",
        help="record the run's bus here (.blf .asc .log .csv, .gz; default runs/SCENARIO_ALGO_TIME.blf)",
    )
    parser.add_argument("--no-log", action="store_true", help="do not record the bus")
    parser.add_argument(
        "--rt-priority",
        type=int,
        metavar="N",
        help="both nodes under SCHED_FIFO at priority N where permitted (processes only)",
    )
    parser.add_argument(
        "--pin-cpus", action="store_true", help="plant on the first CPU, controller on the last (processes only)"
    )
    add_spin_argument(parser)
    parser.add_argument(
        "--timeout",
        type=float,
        default=300.0,
        metavar="S",
        help="give up (and kill the nodes) after this many seconds (default 300)",
    )
    add_format_argument(parser)
    parser.set_defaults(func=run)


def default_log_path(scenario: str, algo: str) -> str:
    """``runs/SCENARIO_ALGO_TIME.blf``; the default's own directory is made here."""
    try:
        Path("runs").mkdir(exist_ok=True)
    except OSError as exc:
        raise CliError(
            f"runs: cannot make the default log directory: {exc.strerror or exc} (give --log or --no-log)"
        ) from None
    return f"runs/{scenario}_{algo}_{time.strftime('%Y%m%d-%H%M%S')}.blf"


def realtime_args(args: argparse.Namespace) -> tuple[list[str], list[str]]:
    """The children's --rt-priority and --cpu arguments (plant, controller)."""
    import os

    common = ["--rt-priority", str(args.rt_priority)] if args.rt_priority is not None else []
    common += ["--spin", repr(args.spin)]
    if not args.pin_cpus:
        return common, common
    last = (os.cpu_count() or 1) - 1
    return [*common, "--cpu", "0"], [*common, "--cpu", str(last)]


def run(args: argparse.Namespace) -> int:
    scenario = scenario_from(args)
    check_secoc(args, load_codec(args.dbc))  # a DBC that does not match, or no key, fails here, before any node starts
    if torque_on_hydraulic(args.actuator, args.output, args.controller):
        raise CliError(f"{TORQUE_ON_HYDRAULIC}: use --output valve (the default for it)")
    service_cfg = service_config(args, scenario)
    plant_cfg = plant_config(args, args.controller, gains_for(args.controller, service_cfg.controller.gains))
    if args.control_period is not None and args.control_period != 1.0 / args.rate:
        raise CliError("--control-period must equal 1/--rate on a bus: the plant sets the cycle (leave it out)")
    spec = bus_spec(args)
    log_path = None if args.no_log else (args.log or default_log_path(scenario.name, label(args.controller)))
    with stop_on_signals() as stop:
        try:
            if spec.interface in (None, "virtual"):
                # threads share one interpreter lock: a node polling the bus would starve the other
                service_cfg, plant_cfg = replace(service_cfg, spin_us=0.0), replace(plant_cfg, spin_us=0.0)
                outcome = run_in_process(scenario, service_cfg, plant_cfg, stop, spec.channel, log_path)
            else:
                outcome = run_in_processes(
                    scenario,
                    args.scenario,
                    spec,
                    service_cfg,
                    plant_cfg,
                    stop,
                    args.timeout,
                    log_path,
                    realtime_args(args),
                    args.overrides,
                )
        except (BusError, NodeFailed, LogError) as exc:
            raise CliError(str(exc)) from None
    summary = outcome.summary
    summary["nodes_ok"] = outcome.ok
    summary["failures"] = outcome.failures
    if args.format == "json":
        print_json(summary)
    else:
        text = [format_text(summary), plant_text(summary["plant"])]
        if summary.get("controller_node"):
            text.append(controller_text(summary["controller_node"]))
        if summary.get("log"):
            log = summary["log"]
            text.append(
                f"  log               {log['path']}: {log.get('frames', 0)} frames, "
                f"{log.get('lost_total', 0)} lost by alive counter"
                + (f", ERROR {log['error']}" if log.get("error") else "")
            )
        text += [f"  FAILED: {f}" for f in outcome.failures]
        print("\n".join(text))
    return 0 if outcome.ok else 1
