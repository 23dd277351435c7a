"""``abs-hil envelope``: every stop judged against the driver alone (locked wheels)."""

from __future__ import annotations

import argparse

from abs_hil.cli.common import add_format_argument, int_in, print_json, writable_dir
from abs_hil.core.actuators import ACTUATORS
from plant_emulator.scenario import shipped_scenarios


def add_subparser(sub: argparse._SubParsersAction) -> None:
    from abs_hil.tools.envelope import CONTROLLERS

    parser = sub.add_parser(
        "envelope",
        help="judge every scenario x controller x actuator x inputs against locked wheels",
        description="Run every shipped scenario with each built-in controller, each actuator, on the "
        "controller's own estimates and on the truth, beside the locked-wheel stop (controller none) of "
        "the same scenario and actuator, and judge each stop by the envelope's claims (docs/model.md, "
        "'The envelope'). Exit 1 if a stop breaks one.",
    )
    parser.add_argument("--scenario", action="append", choices=shipped_scenarios(), help="only these (repeatable)")
    parser.add_argument("--controller", "--algo", action="append", choices=CONTROLLERS, help="only these (repeatable)")
    parser.add_argument("--actuator", action="append", choices=sorted(ACTUATORS), help="only these (repeatable)")
    parser.add_argument(
        "--inputs", choices=("both", "estimated", "truth"), default="both", help="which inputs (default both)"
    )
    parser.add_argument(
        "--workers",
        type=int_in(0, 256),
        metavar="N",
        help="embedded Dask workers (default one per core; 0: in this process)",
    )
    parser.add_argument("--out", type=writable_dir, metavar="DIR", help="also write DIR/envelope.json")
    add_format_argument(parser)
    parser.set_defaults(func=run)


def format_text(judged: list[dict]) -> str:
    lines = [
        f"{'scenario':17} {'controller':11} {'actuator':10} {'inputs':9} {'BD/BDmin':>9} {'locked':>7} "
        f"{'heading':>8} {'lock>15':>8}  verdict"
    ]
    for r in judged:
        verdict = "; ".join(r["violations"]) or "inside"
        lines.append(
            f"{r['scenario']:17} {r['controller']:11} {r['actuator']:10} {r['inputs'].split()[0]:9} "
            f"{r['bd_ratio']:9.4f} {r['locked_bd_ratio']:7.4f} {r['heading_deviation_deg']:8.1f} "
            f"{r['lock_above_15kmh_s']:8.3f}  {verdict}"
        )
    bad = [r for r in judged if r["violations"]]
    lines.append(f"\n{len(bad)} of {len(judged)} stops outside the envelope" + (":" if bad else ""))
    lines += [f"  {r['command']}" for r in bad]
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    from abs_hil.tools.envelope import CONTROLLERS, cases, run_envelope, write_envelope

    inputs = {"both": (False, True), "estimated": (False,), "truth": (True,)}[args.inputs]
    jobs = cases(
        args.scenario,
        tuple(args.controller or CONTROLLERS),
        tuple(args.actuator or sorted(ACTUATORS)),
        inputs,
    )
    judged = run_envelope(jobs, args.workers)
    if args.out:
        write_envelope(judged, args.out)
    if args.format == "json":
        print_json({"stops": judged, "outside": sum(bool(r["violations"]) for r in judged)})
    else:
        print(format_text(judged))
    return 1 if any(r["violations"] for r in judged) else 0
