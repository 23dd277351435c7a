"""``abs-hil compliance``: the R13-H Annex 6 and FMVSS 135 procedures as pass/fail checks."""

from __future__ import annotations

import argparse
import copy
import tempfile
import threading
import time
from contextlib import ExitStack
from dataclasses import dataclass, replace
from pathlib import Path

from abs_hil.analysis.series import read_csv
from abs_hil.cli.common import (
    CliError,
    add_controller_arguments,
    add_format_argument,
    positive_float,
    print_json,
    progress_shown,
    writable_dir,
)
from abs_hil.cli.junit import FAILED, PASSED, SKIPPED, Verdict, add_junit_argument, write_junit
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
from abs_hil.cli.pages import write_page
from abs_hil.cli.simulate import run_config
from abs_hil.cli.sweep import add_cluster_arguments
from abs_hil.controllers import gains_for, gains_label, label, make_controller
from abs_hil.core.actuators import ACTUATORS
from abs_hil.nodes.bus import BusError, BusSpec, add_bus_arguments
from abs_hil.nodes.loop import (
    INPUTS,
    RunConfig,
    RunResult,
    check_output,
    controller_config,
    default_gains,
    result_from,
)
from abs_hil.tools.compliance.procedures import PROCEDURES, OfflineRunner, Stop
from abs_hil.tools.compliance.suite import SuiteResult, run_suite, tally, write_report
from abs_hil.tools.compliance.vehicle import LOAD_STATES, VehicleDataError, load_vehicle_data
from abs_hil.tools.runner import NodeFailed, run_in_process, run_in_processes
from abs_hil.tools.sweep.engine import yaml_scalar
from plant_emulator.scenario import ScenarioError, load_scenario


def add_subparser(sub: argparse._SubParsersAction) -> None:
    parser = sub.add_parser(
        "compliance",
        help="run the UN R13-H Annex 6 and FMVSS 135 procedures and judge every criterion",
        description="Run the regulation's test procedures with one controller (offline by default, or over "
        "a bus with the realtime nodes in lockstep), judge each criterion and write compliance.md, "
        "compliance.json and a figure per procedure. Exit 0 when every applicable criterion passes, 1 when "
        "one fails or none of the controller's applies (NO VERDICT: e.g. no ABS cycling), 2 on bad input. "
        "Select-low at the rear is on, as in production ABS (--individual-rear).",
    )
    add_controller_arguments(parser)
    parser.add_argument(
        "--individual-rear",
        dest="select_low",
        action="store_false",
        help="control the rear wheels one by one instead of select-low",
    )
    parser.set_defaults(select_low=True)
    parser.add_argument("--actuator", choices=sorted(ACTUATORS), default="hydraulic", help="default hydraulic")
    parser.add_argument(
        "--plant-step", type=positive_float, default=None, metavar="S", help="plant step in seconds (default 0.0005)"
    )
    parser.add_argument(
        "--vehicle",
        choices=(*LOAD_STATES, "both"),
        default="both",
        help="load state(s) to test (default both)",
    )
    parser.add_argument(
        "--vehicle-data",
        metavar="YAML",
        help="test vehicle: surfaces, load states, full force, v_max (default: the shipped passenger car)",
    )
    parser.add_argument(
        "--procedure",
        action="append",
        choices=list(PROCEDURES),
        metavar="NAME",
        help=f"run only this procedure, repeatable: {', '.join(PROCEDURES)} (default all)",
    )
    parser.add_argument(
        "--quantise",
        action="store_true",
        help="offline: pass values through the DBC's encoding, as the bus does (lockstep gives the same figures)",
    )
    parser.add_argument(
        "--out", type=writable_dir, metavar="DIR", help="report folder (default compliance-out/CONTROLLER-ACTUATOR)"
    )
    add_cluster_arguments(parser)
    add_bus_arguments(parser)
    add_plant_node_arguments(parser)
    add_controller_node_arguments(parser)
    add_spin_argument(parser)
    add_dbc_argument(parser)
    add_secoc_arguments(parser)
    parser.add_argument(
        "--timeout", type=positive_float, default=600.0, metavar="S", help="bus: give up on one stop after S s"
    )
    add_junit_argument(parser)
    add_format_argument(parser)
    parser.set_defaults(func=run)


@dataclass
class BusRunner:
    """Stops run by the realtime nodes over a bus: threads on ``virtual``, processes otherwise."""

    args: argparse.Namespace
    spec: BusSpec
    base_scenario: str
    stop_event: threading.Event

    def __call__(self, stop: Stop) -> RunResult:
        if self.stop_event.is_set():
            raise KeyboardInterrupt
        scenario = load_scenario(self.base_scenario, stop.overrides)
        args = copy.copy(self.args)
        if not stop.abs_on:
            args.controller, args.gains = "none", None
        service_cfg = service_config(args, scenario)
        plant_cfg = plant_config(args, args.controller, gains_for(args.controller, service_cfg.controller.gains))
        if self.spec.interface in (None, "virtual"):
            service_cfg, plant_cfg = replace(service_cfg, spin_us=0.0), replace(plant_cfg, spin_us=0.0)
            outcome = run_in_process(scenario, service_cfg, plant_cfg, self.stop_event, self.spec.channel)
            result = outcome.result
        else:
            overrides = [f"{key}={yaml_scalar(value)}" for key, value in stop.overrides.items()]
            with tempfile.TemporaryDirectory(prefix="abs-hil-compliance-") as tmp:
                csv = str(Path(tmp) / "series.csv")
                start = time.perf_counter()
                outcome = run_in_processes(
                    scenario,
                    self.base_scenario,
                    self.spec,
                    service_cfg,
                    plant_cfg,
                    self.stop_event,
                    self.args.timeout,
                    realtime=(["--spin", repr(args.spin), "--out", csv], ["--spin", repr(args.spin)]),
                    overrides=overrides,
                )
                result = result_from(scenario, run_config(args), None, read_csv(csv), time.perf_counter() - start)
        if self.stop_event.is_set():
            raise KeyboardInterrupt
        if outcome.failures or result is None:
            raise NodeFailed(f"stop {stop.name}: " + "; ".join(outcome.failures or ["no result"]))
        if not result.kpis.reached_exit:  # interrupted (a child forwarded SIGINT), or out of time
            raise NodeFailed(f"stop {stop.name} ended before its exit speed: the suite cannot judge it")
        return result


def _setup(cfg: RunConfig, where: str) -> dict:
    """How the stops ran, for the report."""
    return {
        "controller": cfg.controller,
        "gains": list(cfg.gains) if cfg.gains else None,
        "actuator": cfg.actuator,
        "output": cfg.resolved_output,
        "select_low_rear": cfg.select_low_rear,
        "inputs": INPUTS[cfg.truth_inputs],
        "where": where,
    }


def compliance_verdicts(suite: SuiteResult) -> list[Verdict]:
    """One JUnit test case per criterion, its clause the class name."""
    out = []
    for r in suite.rows:
        name = f"{r.procedure}, {r.load}: {r.criterion}" + (" (precondition)" if r.precondition else "")
        measured = "measured " + ("-" if r.measured is None else f"{r.measured:.4g}")
        measured += f" {r.unit}" if r.unit and r.unit != "-" else ""
        if r.verdict == "pass":
            out.append(Verdict(r.clause, name, PASSED))
        elif r.verdict == "fail":
            out.append(Verdict(r.clause, name, FAILED, f"{measured}, limit {r.limit}", r.note))
        else:  # not applicable, not checked, info: no verdict of the controller
            out.append(Verdict(r.clause, name, SKIPPED, f"{r.verdict}: {measured}" + (f"; {r.note}" if r.note else "")))
    return out


def compliance_page(suite: SuiteResult, files: dict[str, str]) -> str:
    """compliance.html beside compliance.md: the same report, its figures embedded."""
    markdown = Path(files["markdown"]).read_text(encoding="utf-8")
    figures = [f for key, f in files.items() if key not in ("markdown", "json")]
    out = Path(files["markdown"]).with_suffix(".html")
    s = suite.setup
    title = f"Compliance: {s.get('controller', '?')}, {s.get('actuator', '?')} actuator"
    return write_page(out, title, [markdown], figures, suite.verdict, tally(suite))


def format_text(suite: SuiteResult, files: dict[str, str], report_s: float) -> str:
    s = suite.setup
    lines = [
        f"compliance: {s['controller']}{gains_label(s['gains'])}, {s['actuator']} actuator, "
        f"{s['inputs']}, {s['where']}",
    ]
    for r in suite.rows:
        if r.verdict == "info":
            continue
        measured = "-" if r.measured is None else f"{r.measured:.3f}"
        kind = " (precondition)" if r.precondition else ""
        why = f" [{r.note}]" if r.verdict == "not applicable" and r.note else ""
        lines.append(
            f"  {r.verdict.upper():<14} {r.load:<8} {r.clause:<22} {r.criterion}{kind}: {measured} {r.unit} "
            f"({r.limit}){why}"
        )
    failed, applicable = suite.judged()
    pre_failed, preconditions = suite.judged(precondition=True)
    stops = sum(u.stops for u in suite.units)
    lines.append(
        f"  {suite.verdict}: {applicable - failed} of the controller's {applicable} applicable "
        f"criteria passed, {preconditions - pre_failed} of {preconditions} preconditions of the test met; "
        f"{stops} stops in {suite.wall_s:.1f} s, the report in {report_s:.1f} s"
    )
    lines.append(f"  report: {files['markdown']}, {files['html']}")
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    try:
        data = load_vehicle_data(args.vehicle_data)
    except VehicleDataError as exc:
        raise CliError(str(exc)) from None
    procedures = list(dict.fromkeys(args.procedure or PROCEDURES))
    loads = list(LOAD_STATES) if args.vehicle == "both" else [args.vehicle]
    out = args.out or writable_dir(str(Path("compliance-out") / f"{label(args.controller)}-{args.actuator}"))
    cfg = run_config(args)
    try:  # the controller as every stop builds it: bad rule parameters fail here, once
        check_output(cfg)
        base = load_scenario(data.base_scenario)
        gains = cfg.gains or default_gains(base, cfg.controller, cfg.paper_gains)
        make_controller(cfg.controller, controller_config(cfg, gains), cfg.resolved_output)
    except (ValueError, ScenarioError) as exc:
        raise CliError(str(exc)) from None
    try:
        with ExitStack() as stack:
            if BusSpec.given(args):
                suite, client = _on_bus(args, cfg, data, procedures, loads, stack), None
            elif args.secoc or args.secoc_key:
                raise CliError("--secoc is for the stops over a bus (--iface, --interface)")
            else:
                client = _client(args, stack)
                runner = OfflineRunner(data.base_scenario, cfg)
                where = "offline" + (", quantised" if cfg.quantise else "")
                suite = run_suite(data, procedures, loads, runner, client, _setup(cfg, where), progress_shown(args))
            start = time.perf_counter()
            files = write_report(suite, out, client)
            files["html"] = compliance_page(suite, files)
            report_s = time.perf_counter() - start
    except (BusError, NodeFailed, VehicleDataError, ScenarioError) as exc:
        raise CliError(str(exc)) from None
    if args.junit:
        write_junit(args.junit, f"abs-hil compliance: {cfg.controller}, {cfg.actuator}", compliance_verdicts(suite))
    if args.format == "json":
        print_json(
            {
                "passed": suite.passed,
                "verdict": suite.verdict,
                "files": files,
                "setup": suite.setup,
                "wall_s": round(suite.wall_s, 3),
                "rows": [r.__dict__ for r in suite.rows],
            }
        )
    else:
        print(format_text(suite, files, report_s))
    return 0 if suite.passed else 1


def _client(args: argparse.Namespace, stack: ExitStack):
    """A Dask client (embedded LocalCluster, or --scheduler), None with --workers 0."""
    from abs_hil.tools.sweep.engine import SweepError, connect

    if args.workers == 0 and not args.scheduler:
        return None
    try:
        return connect(args.scheduler, args.workers, stack)
    except SweepError as exc:
        raise CliError(str(exc)) from None


def _on_bus(args, cfg: RunConfig, data, procedures: list[str], loads: list[str], stack: ExitStack) -> SuiteResult:
    check_secoc(args, load_codec(args.dbc))  # a DBC that does not match, or no key, fails before any node starts
    if args.control_period is not None and args.control_period != 1.0 / args.rate:
        raise CliError("--control-period must equal 1/--rate on a bus: the plant sets the cycle (leave it out)")
    spec = bus_spec(args)
    where = f"over the bus ({spec.interface or 'python-can configuration'}, {args.mode})"
    stop = stack.enter_context(stop_on_signals())
    runner = BusRunner(args, spec, data.base_scenario, stop)
    return run_suite(data, procedures, loads, runner, None, _setup(cfg, where), progress_shown(args))
