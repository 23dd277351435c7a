"""Offline simulation speed: simulated seconds per wall second, and where the time goes.

Prints figures; asserts nothing (the machines are shared and noisy). Run with
``.venv/bin/python benchmarks/bench_simulate.py [--repeat N] [--profile]``.
"""

from __future__ import annotations

import argparse
import cProfile
import io
import pstats

from abs_hil.simulation import RunConfig, simulate
from plant_emulator.scenario import load_scenario

TARGET = 20.0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=5, help="runs per case; the best is reported")
    parser.add_argument("--profile", action="store_true", help="also print a cProfile breakdown of high_mu smc-ndob")
    args = parser.parse_args()
    header = f"{'scenario':9} {'controller':9} {'actuator':8} {'sim s':>6} {'wall s':>7} {'x real time':>11}"
    print(f"{header} (target >= {TARGET:g}x)")
    for name in ("high_mu", "low_mu"):
        scenario = load_scenario(name)
        for controller in ("smc-ndob", "smc", "none"):
            for actuator in ("ideal", "lag"):
                runs = [
                    simulate(scenario, RunConfig(controller=controller, actuator=actuator)) for _ in range(args.repeat)
                ]
                best = min(r.wall_s for r in runs)
                sim = float(runs[0].series["t"][-1])
                print(f"{name:9} {controller:9} {actuator:8} {sim:6.3f} {best:7.3f} {sim / best:10.1f}x")
    if args.profile:
        scenario = load_scenario("high_mu")
        profiler = cProfile.Profile()
        profiler.runcall(simulate, scenario, RunConfig(controller="smc-ndob"))
        text = io.StringIO()
        pstats.Stats(profiler, stream=text).sort_stats("tottime").print_stats(12)
        print(text.getvalue())


if __name__ == "__main__":
    main()
