"""``abs-hil benchmark``: a controller against the built-in ones on the frozen, versioned set."""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from abs_hil.cli.common import (
    CliError,
    add_controllers_argument,
    add_format_argument,
    print_json,
    progress_shown,
    writable_dir,
)
from abs_hil.cli.junit import FAILED, PASSED, Verdict, add_junit_argument, write_junit
from abs_hil.cli.pages import write_page
from abs_hil.cli.sweep import add_cluster_arguments


def add_subparser(sub: argparse._SubParsersAction) -> None:
    parser = sub.add_parser(
        "benchmark",
        help="score controllers against the built-in ones on a frozen, versioned set of stops",
        description="Run every controller given (and the built-in SMC, SMC+NDOB and rule-based ABS as "
        "baselines) over the benchmark's set: every shipped scenario on the ideal and hydraulic "
        "actuators, seeded variations with model error, a lost wheel sensor, and the regulation "
        "suite; score each with the documented cost (docs/benchmark.md). Writes benchmark.md, "
        "benchmark.json, benchmark.html and benchmark.png. Exit 1 if a controller fails to run.",
    )
    add_controllers_argument(parser, " (repeatable; default: the baselines alone)")
    parser.add_argument("--no-compliance", action="store_true", help="leave the regulation suite out of the cost")
    add_cluster_arguments(parser)
    parser.add_argument("--out", type=writable_dir, metavar="DIR", help="output folder (default benchmark-out)")
    add_junit_argument(parser)
    add_format_argument(parser)
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from abs_hil.analysis.conclusions import check_conclusions
    from abs_hil.analysis.conclusions import figure as conclusions_figure
    from abs_hil.analysis.conclusions import markdown as conclusions_md
    from abs_hil.tools import benchmark as b
    from abs_hil.tools.sweep.engine import SweepError

    controllers = b.default_controllers(args.controllers or [])
    out = Path(args.out or writable_dir("benchmark-out"))
    start = time.perf_counter()
    try:
        scores, workers = b.run_benchmark(
            controllers,
            args.scheduler,
            args.workers,
            None if args.no_compliance else b.compliance_of,
            progress_shown(args),
        )
    except SweepError as exc:
        raise CliError(str(exc)) from None
    found = check_conclusions()  # the paper's comparison under what an ECU faces
    data = b.report(scores, time.perf_counter() - start, workers) | {"paper_conclusions": found}
    out.mkdir(parents=True, exist_ok=True)
    (out / "benchmark.json").write_text(json.dumps(data, indent=2) + "\n", encoding="utf-8")
    text = b.markdown(data) + "\n" + conclusions_md(found)
    (out / "benchmark.md").write_text(text, encoding="utf-8")
    b.figure(data, str(out / "benchmark.png"))
    conclusions_figure(found, str(out / "conclusions.png"))
    failed = [s for s in scores if s.errors]
    verdict = "FAIL" if failed else None
    title = f"abs-hil benchmark v{b.SET_VERSION} (cost v{b.COST_VERSION})"
    write_page(out / "benchmark.html", title, [text], [out / "benchmark.png", out / "conclusions.png"], verdict)
    if args.junit:
        write_junit(args.junit, title, benchmark_verdicts(data))
    if args.format == "json":
        shown = {k: v for k, v in data.items() if k not in ("controllers", "paper_conclusions")}
        verdicts = {k: v["verdict"] for k, v in found["verdicts"].items()}
        print_json({"out": str(out), **shown, "ranking": _ranking(data), "paper_conclusions": verdicts})
    else:
        print(text.split("\n## The cost")[0].rstrip())
        print("\n" + conclusions_md(found).split("\n| condition |")[0].rstrip())
        print(f"\nwritten: {out}/benchmark.md, benchmark.json, benchmark.html, benchmark.png, conclusions.png")
    for s in failed:
        print(f"abs-hil benchmark: {s.controller}: {len(s.errors)} stop(s) did not run: {s.errors[0]}", file=sys.stderr)
    return 1 if failed else 0


def _ranking(data: dict) -> list[dict]:
    ranked = sorted(data["controllers"], key=lambda c: c["terms"]["total"])
    return [{"controller": c["controller"], "terms": c["terms"], "errors": len(c["errors"])} for c in ranked]


def benchmark_verdicts(data: dict) -> list[Verdict]:
    """One test case per controller and stop: failed where the stop did not run (its error),
    passed with its cost otherwise; the score is the controller's case's message."""
    out = []
    for c in data["controllers"]:
        total = c["terms"]["total"]
        out.append(Verdict(c["label"], "score", FAILED if c["errors"] else PASSED, f"cost {total:.3f}"))
        out += [Verdict(c["label"], "stop", FAILED, error) for error in c["errors"]]
    return out
