"""How much the DBC's signal resolution moves each KPI: simulate vs simulate --quantise.

Prints a table; asserts nothing. ``.venv/bin/python benchmarks/quantisation_effect.py``
"""

from __future__ import annotations

from abs_hil.nodes.loop import RunConfig, simulate
from plant_emulator.scenario import load_scenario


def main() -> None:
    print(f"{'scenario':9} {'controller':9} {'KPI':8} {'offline':>14} {'quantised':>14} {'change %':>9}")
    for name in ("high_mu", "low_mu"):
        scenario = load_scenario(name)
        for controller in ("smc", "smc-ndob"):
            plain = simulate(scenario, RunConfig(controller=controller)).summary()
            quant = simulate(scenario, RunConfig(controller=controller, quantise=True)).summary()
            for key in ("bd_m", "ise", "iaca_nm"):
                change = 100.0 * (quant[key] - plain[key]) / plain[key]
                print(f"{name:9} {controller:9} {key:8} {plain[key]:14.6g} {quant[key]:14.6g} {change:+9.4f}")


if __name__ == "__main__":
    main()
