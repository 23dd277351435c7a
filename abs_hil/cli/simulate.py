"""``abs-hil simulate``: one stop in the offline closed loop, no bus, deterministic."""

from __future__ import annotations

import argparse

from abs_hil.analysis.measurement import MeasurementError, write_series
from abs_hil.cli.common import (
    CliError,
    add_controller_arguments,
    add_format_argument,
    add_plant_arguments,
    algo_values,
    figure_file,
    measurement_file,
    print_json,
    scenario_from,
    supervisor_text,
)
from abs_hil.controllers import gains_label
from abs_hil.nodes.loop import RunConfig, RunResult, simulate
from plant_emulator.plant import DEFAULT_PLANT_STEP_S


def add_subparser(sub: argparse._SubParsersAction) -> None:
    parser = sub.add_parser(
        "simulate",
        help="run one stop offline (no CAN bus)",
        description="Run one braking stop in the offline closed loop and print its KPIs.",
    )
    add_plant_arguments(parser)
    add_controller_arguments(parser)
    parser.add_argument(
        "--quantise",
        action="store_true",
        help="pass measurements and commands through the DBC's encoding, as the bus does",
    )
    parser.add_argument(
        "-o",
        "--out",
        type=measurement_file,
        metavar="FILE",
        help="write the time series (one row per control period) as the suffix says: .csv, .mf4 or .parquet",
    )
    parser.add_argument("--plot", type=figure_file, metavar="PNG", help="write the paper-style figure of the run")
    add_format_argument(parser)
    parser.set_defaults(func=run)


def run_config(args: argparse.Namespace) -> RunConfig:
    return RunConfig(
        controller=args.controller,
        actuator=args.actuator,
        gains=args.gains,
        paper_gains=args.paper_gains,
        control_period_s=args.control_period or 0.001,
        plant_step_s=args.plant_step or DEFAULT_PLANT_STEP_S,
        tire_model_error=args.tire_model_error,
        boundary_layer=args.boundary_layer,
        quantise=args.quantise,
        output=args.output,
        select_low_rear=args.select_low,
        algo_params=args.algo_params,
        algo_values=algo_values(args),
        truth_inputs=args.truth_inputs,
    )


def format_text(summary: dict) -> str:
    """A short human-readable summary of a run."""
    lines = [
        f"scenario {summary['scenario']}, controller {summary['controller']}{gains_label(summary['gains'])}, "
        f"actuator {summary['actuator']}",
        f"  braking distance  {summary['bd_m']:.3f} m  (bound {summary['bd_min_m']:.3f} m, "
        f"ratio {summary['bd_ratio']:.4f})",
        f"  stop time         {summary['stop_time_s']:.3f} s",
        f"  ISE               {summary['ise']:.6f} s  (per wheel FL FR RL RR: "
        + " ".join(f"{v:.6f}" for v in summary["ise_per_wheel"])
        + ")",
        f"  IACA              {figure(summary['iaca_nm'], '.4g', 'N m')}",
        f"  wheel lock        {'YES' if summary['wheel_lock'] else 'no'} (longest {summary['max_lock_s']:.3f} s)",
        f"  heading           max deviation {figure(summary['heading_deviation_deg'], '.2f', 'deg')}, "
        f"max yaw rate {figure(summary['max_yaw_rate_dps'], '.2f', 'deg/s')}",
        f"  simulated {summary['sim_s']:.3f} s in {summary['wall_s']:.3f} s wall "
        f"({summary['sim_s'] / max(summary['wall_s'], 1e-9):.1f}x real time)",
    ]
    if summary.get("valve_switches_per_s") is not None:
        lines.insert(-1, f"  valves            {summary['valve_switches_per_s']:.1f} switches/s per wheel")
    lines.insert(1, "  inputs            " + inputs_text(summary))
    if summary.get("commands_refused"):  # never applied: the driver braked those cycles
        refused = ", ".join(f"{cause} {n}" for cause, n in summary["commands_refused"].items())
        lines.insert(-1, f"  refused commands  {refused} (controllers/guard.py)")
    if summary.get("supervisor"):  # a node's summary has it in the controller's part
        lines.insert(-1, "  supervisor        " + supervisor_text(summary["supervisor"]))
    if summary["bd_ratio"] < 1.0:
        lines.append(
            "  WARNING: the braking distance is below the physical bound (every tyre at its peak force): "
            "this result cannot be right"
        )
    if not summary["reached_exit"]:
        lines.append("  WARNING: the exit speed was not reached within the scenario's max_time_s")
    return "\n".join(lines)


def figure(value: float | None, spec: str, unit: str) -> str:
    """A quantity with its unit, or ``n/a`` where the source cannot give it (a log's heading)."""
    return "n/a" if value is None else f"{value:{spec}} {unit}"


def inputs_text(summary: dict) -> str:
    """What the controller's inputs were and, estimated, how far off (p99 during ABS above 10 km/h)."""
    if summary.get("inputs") != "estimated":
        return "truth inputs (bench only: the plant's true speed and loads)"
    text = "estimated"
    errors = summary.get("estimation") or {}
    speed, load = errors.get("speed", {}), errors.get("wheel_load", {})
    if speed.get("samples") and load.get("samples"):
        text += f" (p99 error: speed {100 * speed['rel_p99']:.2f} %, wheel load {100 * load['rel_p99']:.2f} %)"
    lost = [
        w
        for w, at in zip(
            ("FL", "FR", "RL", "RR"),
            (summary.get("sensor_monitoring") or {}).get("wheel_sensor_lost_at_s", (None,) * 4),
            strict=True,
        )
        if at is not None
    ]
    if lost:
        text += f"; wheel sensor lost: {', '.join(lost)}"
    if (summary.get("sensor_monitoring") or {}).get("inertial_fault_at_s") is not None:
        text += "; inertial sensor faulty"
    return text


def report_result(result: RunResult, args: argparse.Namespace) -> None:
    """Write the requested files and print the summary."""
    if args.out:
        try:
            write_series(result.series, args.out, comment=f"abs-hil simulate: {result.summary()['scenario']}")
        except MeasurementError as exc:
            raise CliError(str(exc)) from None
    if args.plot:
        from abs_hil.analysis.plots import plot_run

        plot_run(result, args.plot)
    summary = result.summary()
    if args.format == "json":
        print_json(summary)
    else:
        print(format_text(summary))


def run(args: argparse.Namespace) -> int:
    try:  # a ControllerError (the law's own code failed) ends the command with exit 1 (cli.main)
        result = simulate(scenario_from(args), run_config(args))
    except ValueError as exc:  # e.g. a torque output on the hydraulic actuator, bad rule parameters
        raise CliError(str(exc)) from None
    report_result(result, args)
    return 0
