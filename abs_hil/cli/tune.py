"""``abs-hil tune``: a controller's gains tuned with Optuna over a sweep's variations, on Dask."""

from __future__ import annotations

import argparse
from pathlib import Path

from abs_hil.cli.common import (
    CONTROLLER_HELP,
    CliError,
    add_format_argument,
    add_spec_argument,
    controller_spec,
    positive_int,
    print_json,
    progress_shown,
    writable_dir,
)
from abs_hil.cli.sweep import add_cluster_arguments, load


def add_subparser(sub: argparse._SubParsersAction) -> None:
    parser = sub.add_parser(
        "tune",
        help="tune a controller's gains or parameters with Optuna over a sweep's variations, on Dask",
        description="Minimise a KPI (the worst over the spec's runs, or a quantile), or two at once "
        "(their Pareto front), over the SMC gains (tune.gains) or the parameters a controller "
        "declares (tune.params); the spec's criteria are constraints. Writes best_gains.yaml "
        "(for --gains) or best_params.yaml (for --algo-params), trials.parquet, tune.md, tune.json "
        "and tune.png.",
    )
    add_spec_argument(parser, "a sweep spec with a tune: section")
    parser.add_argument(
        "--algo",
        "--controller",
        dest="controller",
        type=controller_spec,
        required=True,
        metavar="ALGO",
        help=CONTROLLER_HELP,
    )
    parser.add_argument("--trials", type=positive_int, metavar="N", help="trials (default: the spec's tune.trials)")
    parser.add_argument(
        "--runs",
        type=positive_int,
        metavar="N",
        help="each trial over N of the spec's runs only, spread evenly over it",
    )
    add_cluster_arguments(parser)
    parser.add_argument("--out", type=writable_dir, metavar="DIR", help="output folder (default tune-out/NAME)")
    add_format_argument(parser)
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from abs_hil.tools.sweep.engine import SweepError
    from abs_hil.tools.sweep.spec import SpecError
    from abs_hil.tools.sweep.tune import tune

    spec = load(args.spec)
    out = args.out or writable_dir(str(Path("tune-out") / spec.name))
    try:
        outcome = tune(
            spec, args.controller, out, args.trials, args.scheduler, args.workers, args.runs, progress_shown(args)
        )
    except (SpecError, SweepError) as exc:
        raise CliError(str(exc)) from None
    if args.format == "json":
        print_json({"out": out, "best": outcome.best, "start": outcome.start, "pareto": outcome.pareto})
        return 0
    print((Path(out) / "tune.md").read_text(encoding="utf-8").split("\n## Every trial")[0].rstrip())
    best = f"{out}/{outcome.best_file}"
    print(f"\nwritten: {best} (use: {outcome.flag} {best}), trials.parquet, tune.md, tune.png")
    return 0
