"""``abs-hil sweep-report``: distributions, failure rates, worst runs and figures of a sweep."""

from __future__ import annotations

import argparse
from pathlib import Path

from abs_hil.cli.common import CliError, add_format_argument, int_in, print_json


def add_subparser(sub: argparse._SubParsersAction) -> None:
    parser = sub.add_parser(
        "sweep-report",
        help="report on a sweep's results: KPI distributions, failures, worst runs, figures",
        description="Read a sweep's results folder; write report.md, report.json, hist.png and one "
        "kpi_vs_PARAM.png per numeric parameter into it, and print the report.",
    )
    parser.add_argument("dir", metavar="DIR", help="the sweep's results folder (abs-hil sweep --out)")
    parser.add_argument(
        "--worst", type=int_in(1, 1000), default=5, metavar="N", help="worst runs listed per KPI (default 5)"
    )
    add_format_argument(parser)
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from abs_hil.tools.sweep.engine import SweepError
    from abs_hil.tools.sweep.report import build_sweep_report

    if not Path(args.dir).is_dir():
        raise CliError(f"{args.dir}: no such folder (a sweep's --out)")
    try:
        report = build_sweep_report(args.dir, args.worst)
    except SweepError as exc:
        raise CliError(str(exc)) from None
    except OSError as exc:
        raise CliError(f"{args.dir}: cannot write the report: {exc.strerror or exc}") from None
    if args.format == "json":
        print_json(report)
    else:
        print((Path(args.dir) / "report.md").read_text(encoding="utf-8"), end="")
        print(f"written: {args.dir}/report.md, report.json, " + ", ".join(Path(f).name for f in report["figures"]))
    return 0
