"""``abs-hil report``: reproduce the paper's Table 3 and figures."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from abs_hil.cli.common import (
    add_controllers_argument,
    add_format_argument,
    print_json,
    progress_shown,
    writable_dir,
)
from abs_hil.cli.pages import write_page


def add_subparser(sub: argparse._SubParsersAction) -> None:
    parser = sub.add_parser(
        "report",
        help="reproduce the paper's Table 3 and figures, and the scenario matrix",
        description="Run both paper scenarios with SMC, SMC+NDOB and SMC at the NDOB's gains, "
        "write a Markdown table beside the paper's numbers, and PNG figures; check each of the paper's "
        "conclusions under what an ECU faces (conclusions.md); then every "
        "controller on every shipped scenario with every actuator (matrix.md, matrix.json); and both as "
        "one self-contained page, index.html.",
    )
    parser.add_argument(
        "--out", type=writable_dir, default="report", metavar="DIR", help="output folder (default ./report)"
    )
    parser.add_argument(
        "--only",
        choices=("paper", "conclusions", "matrix"),
        help="build only the paper's tables, only the check of its conclusions, or only the matrix",
    )
    add_controllers_argument(parser, ": in the matrix too, beside the built-in ones (repeatable)")
    add_format_argument(parser)
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from abs_hil.analysis.conclusions import check_conclusions
    from abs_hil.analysis.conclusions import figure as conclusions_figure
    from abs_hil.analysis.conclusions import markdown as conclusions_md
    from abs_hil.analysis.report import build_report
    from abs_hil.tools.matrix import build_matrix

    text = args.format == "text"
    out, written = Path(args.out), {}
    if args.only in (None, "paper"):
        result = build_report(args.out, progress_shown(args))
        written["paper"] = [str(out / "report.md"), str(out / "report.json"), *map(str, sorted(out.glob("fig_*.png")))]
        if text:
            print(Path(result["markdown"]).read_text(encoding="utf-8"))
            print(f"written: {args.out}/report.md, report.json and fig_*.png")
    if args.only in (None, "conclusions"):
        found = check_conclusions()
        out.mkdir(parents=True, exist_ok=True)
        (out / "conclusions.json").write_text(json.dumps(found, indent=2) + "\n", encoding="utf-8")
        (out / "conclusions.md").write_text(conclusions_md(found), encoding="utf-8")
        conclusions_figure(found, str(out / "fig_conclusions.png"))
        written["conclusions"] = [str(out / f) for f in ("conclusions.md", "conclusions.json", "fig_conclusions.png")]
        if text:
            print(conclusions_md(found))
            print(f"written: {args.out}/conclusions.md, conclusions.json, fig_conclusions.png")
    if args.only in (None, "matrix"):
        matrix = build_matrix(args.out, progress=progress_shown(args), extra=tuple(args.controllers or ()))
        written["matrix"] = [str(out / "matrix.md"), str(out / "matrix.json")]
        if text:
            print(Path(matrix["markdown"]).read_text(encoding="utf-8"))
            print(f"written: {args.out}/matrix.md, matrix.json")
    parts = [out / name for name in ("report.md", "conclusions.md", "matrix.md") if (out / name).is_file()]
    page = write_page(
        out / "index.html",
        "abs-hil report: the paper's Table 3, its conclusions checked, and the scenario matrix",
        [p.read_text(encoding="utf-8") for p in parts],
        sorted(out.glob("fig_*.png")),
    )
    if text:
        print(f"written: {page} (one self-contained page)")
    else:
        print_json(
            {part: _json(out / f"{name}.json") for part, name in _PARTS if part in written}
            | {
                "written": [
                    *(f for part in ("paper", "conclusions", "matrix") for f in written.get(part, ())),
                    str(page),
                ]
            }
        )
    return 0


#: Each part of the report and the file its figures are in.
_PARTS = (("paper", "report"), ("conclusions", "conclusions"), ("matrix", "matrix"))


def _json(path: Path) -> object:
    return json.loads(path.read_text(encoding="utf-8"))
