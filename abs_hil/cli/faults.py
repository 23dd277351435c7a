"""``abs-hil faults``: run the fault campaign and print the fault matrix."""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time
from pathlib import Path

from abs_hil.cli.common import (
    CliError,
    add_controller_choice,
    add_format_argument,
    cycle_rate,
    print_json,
    writable_dir,
)
from abs_hil.cli.junit import FAILED, PASSED, SKIPPED, Verdict, add_junit_argument, write_junit
from abs_hil.cli.nodes import add_dbc_argument, add_secoc_arguments, bus_side, check_secoc, command_age, load_codec
from abs_hil.cli.pages import write_page
from abs_hil.contract.secoc import KEY_ENV
from abs_hil.nodes.bus import BusSpec, add_bus_arguments
from abs_hil.tools.faults import CASE_NAMES, CASES, CampaignConfig, CampaignError, run_case
from abs_hil.tools.netns import NetnsError, run_in_netns
from plant_emulator.scenario import ScenarioError, load_scenario

#: The buses of a campaign in its own network namespace (udp_multicast on a private loopback).
NETNS_A = BusSpec("udp_multicast", "239.74.163.2")
NETNS_B = BusSpec("udp_multicast", "239.74.163.3", (("port", 43114),))  # one group per port (see inject)
#: The fields of a row that the JSON and the table carry (the nodes' summaries go to the files).
ROW_FIELDS = (
    "fault",
    "description",
    "detected",
    "detection",
    "detection_ms",
    "reaction",
    "recovery",
    "bd_ratio",
    "bd_ratio_base_braking",
    "wheel_lock",
    "frames_rejected",
    "rejections",
    "logger_frames_lost",
    "logger_frames",
    "warning_lamp_frames",
    "sensor_silence_max_ms",
    "controller_latency_us",
    "missed_commands_pct",
    "abs_lost_at_s",
    "abs_regained_at_s",
    "host_steal_pct",
    "holds",
    "violations",
    "timing_misses",
    "exposed",
    "not_judged",
    "dtcs",
)
#: The exit status when every claim held but an attack succeeded that E2E cannot stop.
EXPOSED = 3


def add_subparser(sub: argparse._SubParsersAction) -> None:
    parser = sub.add_parser(
        "faults",
        help="run the fault-injection campaign and print the fault matrix",
        description="Run one realtime stop per fault (frame loss, delay, jitter, duplication, "
        "reordering, corruption, spoofing, replay, floods, a killed plant or controller) "
        "with every node as its own process, and print what detected each fault and how "
        "fast, the reaction and recovery, BD/BD_min, frames rejected and frames lost by "
        "the logger. Without a bus A, it runs over udp_multicast in a private network "
        "namespace of its own (needs unshare). Exit 1 if any case breaks what must hold; 3 if all "
        "hold but an attack succeeded that the contract cannot stop (E2E is not authentication).",
    )
    add_bus_arguments(parser, "a", "the plant's bus (--a-iface vcan0, or --a-interface/--a-channel)")
    add_bus_arguments(parser, "b", "the controller's bus behind the gateway (the gateway cases need it)")
    parser.add_argument("--scenario", default="high_mu", help="scenario name or YAML path (default high_mu)")
    add_controller_choice(parser)
    parser.add_argument(
        "--rate",
        type=cycle_rate,
        default=200.0,
        metavar="HZ",
        help="cycle rate (default 200: the campaign's Python gateway adds up to 2 ms a hop; docs/faults.md)",
    )
    parser.add_argument("--only", metavar="NAMES", help=f"comma-separated cases (of: {', '.join(CASE_NAMES)})")
    parser.add_argument(
        "--out",
        type=writable_dir,
        metavar="DIR",
        help="where the logs and node summaries go (default runs/faults-TIME)",
    )
    parser.add_argument(
        "--max-command-age",
        type=command_age,
        default=0,
        metavar="N",
        help="the plant discards commands answering a cycle more than N cycles old (default 0; none: off)",
    )
    parser.add_argument(
        "--seed", type=int, default=0, help="the gateway's random seed, so a campaign repeats (default 0)"
    )
    parser.add_argument(
        "--clear",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="clear the controller's DTCs (UDS 0x14) before each case, so each case's are its own; "
        "with --no-clear they accumulate in DIR/dtc.json and a case's are those of its last run (default: clear)",
    )
    parser.add_argument(
        "--fd",
        action="store_true",
        help="CAN FD buses (python-can's fd=True); with --secoc each secured message is one FD frame",
    )
    add_dbc_argument(parser)
    add_secoc_arguments(parser)
    add_junit_argument(parser)
    add_format_argument(parser)
    parser.set_defaults(func=run)


def _in_own_netns(argv: list[str]) -> int:
    """Run this same command again inside a private network namespace, with its buses."""
    try:
        return run_in_netns([sys.executable, "-m", "abs_hil", *argv, *NETNS_A.to_args("a"), *NETNS_B.to_args("b")])
    except NetnsError as exc:
        raise CliError(f"{exc}, or give the buses with --a-... and --b-...") from None


def _fd(spec: BusSpec | None, fd: bool) -> BusSpec | None:
    """A campaign bus, made CAN FD by ``--fd``."""
    if spec is None or not fd or spec.option("fd"):
        return spec
    return dataclasses.replace(spec, options=(*spec.options, ("fd", True)))


def run(args: argparse.Namespace) -> int:
    args.a, args.b = (_fd(bus_side(args, side), args.fd) for side in ("a", "b"))
    if args.a is None:
        if args.b is not None:
            raise CliError("bus B needs bus A (--a-...)")
        return _in_own_netns(args.argv)
    try:
        load_scenario(args.scenario)
    except ScenarioError as exc:
        raise CliError(str(exc)) from None
    check_secoc(args, load_codec(args.dbc))
    names = tuple(n for n in (args.only or "").split(",") if n) or CASE_NAMES
    unknown = [n for n in names if n not in CASE_NAMES]
    if unknown:
        raise CliError(f"no fault case {unknown[0]!r}; the cases are {', '.join(CASE_NAMES)}")
    out_dir = Path(args.out or f"runs/faults-{time.strftime('%Y%m%d-%H%M%S')}")
    cfg = CampaignConfig(
        bus_a=args.a,
        bus_b=args.b,
        out_dir=out_dir,
        scenario=args.scenario,
        algo=args.controller,
        algo_params=args.algo_params,
        rate_hz=args.rate,
        max_command_age=args.max_command_age,
        seed=args.seed,
        dbc=args.dbc,
        secoc_key=str(Path(args.secoc_key or os.environ[KEY_ENV]).resolve()) if args.secoc else None,
        clear_dtcs=args.clear,
    )
    rows = []
    for case in (c for c in CASES if c.name in names):
        if case.gateway and args.b is None:
            print(f"abs-hil faults: {case.name} skipped: the gateway cases need --b", file=sys.stderr)
            continue
        print(f"abs-hil faults: {case.name}: {case.fault}", file=sys.stderr, flush=True)
        try:
            rows.append(run_case(cfg, case))
        except CampaignError as exc:
            raise CliError(str(exc)) from None
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "faults.json").write_text(json.dumps(rows, indent=2) + "\n")
    markdown = faults_markdown(rows, cfg)
    (out_dir / "faults.md").write_text(markdown, encoding="utf-8")
    verdict = "PASS" if all(row["holds"] and not row["timing_misses"] for row in rows) else "FAIL"
    verdict = "EXPOSED" if verdict == "PASS" and any(row["exposed"] for row in rows) else verdict
    held = sum(row["holds"] for row in rows)
    write_page(
        out_dir / "faults.html",
        f"Fault campaign: {cfg.scenario}, {cfg.algo}",
        [markdown],
        verdict=verdict,
        summary=f"{held} of {len(rows)} cases hold",
    )
    if args.junit:
        write_junit(args.junit, f"abs-hil faults: {cfg.scenario}, {cfg.algo}", faults_verdicts(rows))
    table = [{k: row[k] for k in ROW_FIELDS} for row in rows]
    if args.format == "json":
        print_json(table)
    else:
        print(format_text(table, cfg))
    if not all(row["holds"] and not row["timing_misses"] for row in rows):
        return 1
    return EXPOSED if any(row["exposed"] for row in rows) else 0


def format_text(rows: list[dict], cfg: CampaignConfig) -> str:
    lines = [
        f"fault matrix: {cfg.scenario}, {cfg.algo}, realtime at {cfg.rate_hz:g} Hz; logs in {cfg.out_dir}",
        f"  {'fault':18} {'detected':>10} {'BD/BDmin':>9} {'rejected':>9} {'log lost':>9} {'p99 us':>7} "
        f"{'missed':>7} {'steal':>6}  holds; DTCs set",
    ]
    for row in rows:
        detected = "no" if not row["detected"] else (f"{row['detection_ms']:.1f} ms" if row["detection_ms"] else "yes")
        lines.append(
            f"  {row['fault']:18} {detected:>10} {row['bd_ratio']:>9.4f} {row['frames_rejected']:>9} "
            f"{row['logger_frames_lost']:>9} {row['controller_latency_us']['p99_us'] or 0:>7.0f} "
            f"{row['missed_commands_pct']:>6.1f}% {_pct(row['host_steal_pct']):>6}  "
            f"{('yes' if row['holds'] else 'NO') + (', timing missed' if row['timing_misses'] else '')}"
            f"{', EXPOSED' if row['exposed'] else ''}; {_dtc_cell(row)}"
        )
    for row in rows:
        lines += [
            f"{row['fault']}: {row['description']}",
            f"  detection  {row['detection']}",
            f"  reaction   {row['reaction']}",
            f"  recovery   {row['recovery']}",
        ]
        lines += [f"  VIOLATED   {v}" for v in row["violations"]]
        lines += [f"  EXPOSED    {v}" for v in row["exposed"]]
        lines += [f"  TIMING     {v}" for v in row["timing_misses"]]
    return "\n".join(lines)


def _holds_cell(row: dict) -> str:
    """The campaign table's verdict for a case."""
    if not row["holds"]:
        return "NO"
    if row["exposed"]:
        return "EXPOSED"
    if row["timing_misses"]:
        return "inconclusive (a timing miss on this host)"
    return "not judged" if row["not_judged"] else "yes"


def faults_markdown(rows: list[dict], cfg: CampaignConfig) -> str:
    """The campaign as Markdown: the table, then each case's detection, reaction, recovery and
    what broke (faults.html renders it)."""
    lines = [
        f"# Fault campaign: {cfg.scenario}, {cfg.algo}, realtime at {cfg.rate_hz:g} Hz",
        "",
        f"Logs and node summaries in `{cfg.out_dir}`; what each case must show: docs/faults.md.",
        "",
        "| fault | description | detected | BD/BD_min | rejected | log lost | p99 [us] | missed | steal | DTCs set "
        "| holds |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for row in rows:
        detected = "no" if not row["detected"] else (f"{row['detection_ms']:.1f} ms" if row["detection_ms"] else "yes")
        bd = "-" if row["bd_ratio"] is None else f"{row['bd_ratio']:.4f}"
        lines.append(
            f"| {row['fault']} | {row['description']} | {detected} | {bd} | {row['frames_rejected']} "
            f"| {row['logger_frames_lost']} | {row['controller_latency_us']['p99_us'] or 0:.0f} "
            f"| {row['missed_commands_pct']:.1f} % | {_pct(row['host_steal_pct'])} | {_dtc_cell(row)} "
            f"| {_holds_cell(row)} |"
        )
    for row in rows:
        lines += ["", f"## {row['fault']}: {row['description']}", ""]
        lines += [f"- detection: {row['detection']}", f"- reaction: {row['reaction']}"]
        lines += [f"- recovery: {row['recovery']}"]
        lines += [f"- **violated**: {v}" for v in row["violations"]]
        lines += [f"- **exposed**: {v}" for v in row["exposed"]]
        lines += [f"- timing: {v}" for v in row["timing_misses"]]
        lines += [f"- not judged: {row['not_judged']}"] if row["not_judged"] else []
    return "\n".join(lines) + "\n"


def faults_verdicts(rows: list[dict]) -> list[Verdict]:
    """One JUnit test case per case and claim (the case its class name); a case the host made
    impossible to judge, or its timing missed, is skipped with the evidence, never a pass."""
    out = []
    for row in rows:
        classname = f"faults.{row['fault']}"
        for claim in row["claims"]:
            if row["not_judged"]:
                out.append(Verdict(classname, claim["claim"], SKIPPED, f"not judged: {row['not_judged']}"))
            elif claim["violations"]:
                label = "exposed" if claim["claim"] == "not_exposed" else "violated"
                message = f"{label}: {claim['violations'][0]}"
                out.append(Verdict(classname, claim["claim"], FAILED, message, "\n".join(claim["violations"])))
            else:
                out.append(Verdict(classname, claim["claim"], PASSED))
        if row["timing_misses"]:
            reason = "inconclusive on this host: " + "; ".join(row["timing_misses"])
            out.append(Verdict(classname, "timing", SKIPPED, reason))
        else:
            out.append(Verdict(classname, "timing", PASSED))
    return out


def _dtc_cell(row: dict) -> str:
    """The DTCs a case set, with their status bytes (``-``: none)."""
    return ", ".join(f"{code} ({status:#04x})" for code, status in row["dtcs"].items()) or "-"


def _pct(value: float | None) -> str:
    return "-" if value is None else f"{value:.1f}%"
