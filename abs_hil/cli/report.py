"""``abs-hil report``: reproduce the paper's Table 3 and figures."""

from __future__ import annotations

import argparse
from pathlib import Path


def add_subparser(sub: argparse._SubParsersAction) -> None:
    parser = sub.add_parser(
        "report",
        help="reproduce the paper's Table 3 and figures",
        description="Run both scenarios with SMC, SMC+NDOB and SMC at the NDOB's gains, "
        "write a Markdown table beside the paper's numbers, and PNG figures.",
    )
    parser.add_argument("--out", default="report", metavar="DIR", help="output folder (default ./report)")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from abs_hil.report import build_report

    result = build_report(args.out)
    print(Path(result["markdown"]).read_text(encoding="utf-8"))
    print(f"written: {args.out}/report.md, report.json and fig_*.png")
    return 0
