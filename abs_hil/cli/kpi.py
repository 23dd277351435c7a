"""``abs-hil kpi``: the offline loop's KPIs from a recorded log's decoded signals alone."""

from __future__ import annotations

import argparse
import sys
import time

from abs_hil.analysis.fromlog import LogRun, load_run
from abs_hil.cli.common import CliError, add_format_argument, positive_float, print_json, scenario_from
from abs_hil.cli.nodes import add_dbc_argument, load_codec
from abs_hil.cli.simulate import format_text
from abs_hil.nodes.logs import LogError
from abs_hil.nodes.loop import RunConfig, RunResult, result_from


def add_log_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("log", help="log file (.blf .asc .log .csv, .gz)")
    parser.add_argument(
        "--scenario", default="high_mu", help="scenario of the run: exit speed, wheel radius, bound (default high_mu)"
    )
    parser.add_argument(
        "--rate",
        type=positive_float,
        default=None,
        metavar="HZ",
        help="the plant's cycle rate in the log (default: as its RunControl start states it, else 1000)",
    )
    parser.add_argument(
        "--run",
        type=int,
        default=-1,
        metavar="N",
        help="which stop of a log with several (0 the first, -1 the last; default -1)",
    )
    add_dbc_argument(parser)


def load_log_result(args: argparse.Namespace) -> tuple[RunResult, LogRun]:
    """KPIs of one stop in the log, with the same code and keys as simulate."""
    scenario = scenario_from(args)
    start = time.perf_counter()
    try:
        log = load_run(
            args.log,
            load_codec(args.dbc),
            scenario.vehicle.r_eff_m,
            args.rate,
            scenario.road.uniform_mu or 1.0,
            args.run,
        )
    except LogError as exc:
        raise CliError(str(exc)) from None
    except IndexError:
        raise CliError(f"{args.log}: has no stop number {args.run}") from None
    if log.cycles < 2:
        raise CliError(f"{args.log}: no sensor cycles of the contract found (is this an abs-hil bus log?)")
    cfg = RunConfig(
        controller=log.controller or "unknown",
        actuator="from log",
        control_period_s=1.0 / log.rate_hz,
        truth_inputs=log.inputs == "truth_inputs",
    )
    result = result_from(scenario, cfg, None, log.series, time.perf_counter() - start)
    result.extra = {
        "log": {
            "path": args.log,
            "frames": log.status.frames,
            "cycles": log.cycles,
            "commands": log.commands,
            "stops_in_log": log.runs_in_log,
            "rejections": log.rejections,
            "foreign_frames": log.foreign,
            "stopped_early": log.status.error,
        }
    }
    return result, log


def add_subparser(sub: argparse._SubParsersAction) -> None:
    parser = sub.add_parser(
        "kpi",
        help="KPIs of a recorded run, from its log alone",
        description="Rebuild the stop from the log's decoded signals and compute BD, ISE, "
        "IACA with the offline loop's KPI code (same JSON keys as simulate). "
        "IACA uses the commanded torque, which the ideal actuator applies.",
    )
    add_log_arguments(parser)
    parser.add_argument("--strict", action="store_true", help="exit 1 if the log is damaged")
    add_format_argument(parser)
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    result, log = load_log_result(args)
    summary = result.summary()
    if args.format == "json":
        print_json(summary)
    else:
        print(format_text(summary).replace("simulated", "log covers"))
    if log.status.error:
        print(f"{args.log}: {log.status.error}", file=sys.stderr)
        return 1 if args.strict else 0
    return 0
