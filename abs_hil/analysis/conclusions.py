"""Do the paper's conclusions survive what a real ECU faces? The paper compares SMC with
SMC+NDOB on its two roads, the controller given the true vehicle speed, an ideal actuator and
per-road gains, and concludes that with the observer the braking distance (BD) and the slip
tracking error (ISE) decrease slightly and the chattering (IACA) decreases. Here the same
comparison runs under each condition an ECU meets (its own estimates, one gain set for every
road, the lag actuator, the hydraulic modulator, its tyre model 15 % off either way, the car
laden), and each conclusion is marked: holds (the observer is no worse on every road and
condition), fails (worse on most), weakened (between)."""

from __future__ import annotations

from dataclasses import dataclass

from abs_hil.nodes.loop import RunConfig, simulate
from plant_emulator.scenario import load_scenario

ROADS = ("high_mu", "low_mu")
#: The paper's three KPIs, and what it concluded of each (SMC+NDOB against SMC).
CONCLUSIONS = (
    ("bd_m", "BD", "the braking distance decreases slightly"),
    ("ise", "ISE", "the slip tracking error decreases slightly"),
    ("iaca_nm", "IACA", "the chattering (IACA) decreases"),
)


@dataclass(frozen=True)
class Condition:
    """One set-up both laws run in: the paper's own, or one thing an ECU meets more."""

    name: str
    what: str
    actuator: str = "ideal"
    truth_inputs: bool = False
    paper_gains: bool = False
    tire_model_error: float = 0.0
    mass_kg: float | None = None


CONDITIONS = (
    Condition("paper", "the paper's: true speed, ideal actuator, per-road gains", truth_inputs=True, paper_gains=True),
    Condition("estimates", "the ECU's own estimates and one gain set for every road"),
    Condition("lag", "and the lag actuator", actuator="lag"),
    Condition("hydraulic", "and the hydraulic modulator (valve output)", actuator="hydraulic"),
    Condition("tyre+15", "and the tyre model 15 % above the road's", tire_model_error=0.15),
    Condition("tyre-15", "and the tyre model 15 % below the road's", tire_model_error=-0.15),
    Condition("laden", "and the car laden (1500 kg)", mass_kg=1500.0),
)


def run_pair(condition: Condition, road: str) -> dict[str, dict]:
    """SMC and SMC+NDOB on one road under one condition: each one's summary."""
    overrides = {} if condition.mass_kg is None else {"vehicle.mass_kg": condition.mass_kg}
    scenario = load_scenario(road, overrides)
    out = {}
    for controller in ("smc", "smc-ndob"):
        cfg = RunConfig(
            controller=controller,
            actuator=condition.actuator,
            paper_gains=condition.paper_gains,
            truth_inputs=condition.truth_inputs,
            tire_model_error=condition.tire_model_error,
        )
        out[controller] = simulate(scenario, cfg).summary()
    return out


def verdict(ratios: list[float]) -> str:
    """holds: SMC+NDOB no worse (ratio <= 1) everywhere; fails: worse in most; else weakened."""
    worse = sum(r > 1.0 for r in ratios)
    if worse == 0:
        return "holds"
    return "fails" if worse > len(ratios) / 2 else "weakened"


def check_conclusions() -> dict:
    """Every condition on both roads, the NDOB's KPIs over SMC's, and each conclusion's verdict."""
    cells = []
    for condition in CONDITIONS:
        for road in ROADS:
            pair = run_pair(condition, road)
            smc, ndob = pair["smc"], pair["smc-ndob"]
            cells.append(
                {
                    "condition": condition.name,
                    "road": road,
                    **{f"smc_{k}": smc[k] for k, _, _ in CONCLUSIONS},
                    **{f"ndob_{k}": ndob[k] for k, _, _ in CONCLUSIONS},
                    **{f"ratio_{k}": ndob[k] / smc[k] if smc[k] else None for k, _, _ in CONCLUSIONS},
                    "locked": {"smc": smc["lock_above_15kmh_s"], "smc-ndob": ndob["lock_above_15kmh_s"]},
                }
            )
    verdicts = {}
    for key, name, claim in CONCLUSIONS:
        ratios = [c[f"ratio_{key}"] for c in cells if c[f"ratio_{key}"] is not None]
        ecu = [c[f"ratio_{key}"] for c in cells if c["condition"] != "paper" and c[f"ratio_{key}"] is not None]
        verdicts[name] = {
            "claim": claim,
            "verdict": verdict(ecu),
            "in_the_papers_setting": verdict([c[f"ratio_{key}"] for c in cells if c["condition"] == "paper"]),
            "worse_in": [f"{c['condition']}/{c['road']}" for c in cells if (c[f"ratio_{key}"] or 0.0) > 1.0],
            "ratio_min": min(ratios),
            "ratio_max": max(ratios),
        }
    return {"conditions": [c.__dict__ for c in CONDITIONS], "cells": cells, "verdicts": verdicts}


def markdown(data: dict) -> str:
    """The section: each conclusion's verdict, then every cell's ratios (SMC+NDOB over SMC)."""
    lines = [
        "## Do the paper's conclusions survive?",
        "",
        "SMC+NDOB against SMC on high_mu and low_mu, under the paper's setting and under each condition "
        "an ECU meets (one at a time, over its own estimates and one gain set). A ratio is SMC+NDOB's "
        "KPI over SMC's: below 1 the observer is better. A conclusion holds where the ratio is at most 1 "
        "on every road and ECU condition, fails where it is above 1 on most, and is weakened between "
        "(strictly: a BD longer by a centimetre is longer). The ISE ratios near 0 on low_mu are SMC's locked "
        "wheels (a lock's slip error is large), and so is SMC's lower IACA there (a locked wheel's torque is "
        "steady).",
        "",
        "| paper's conclusion | in the paper's setting | under an ECU's conditions | ratio range | worse in |",
        "| --- | --- | --- | --- | --- |",
    ]
    for name, v in data["verdicts"].items():
        worse = ", ".join(v["worse_in"]) or "-"
        lines.append(
            f"| {name}: {v['claim']} | {v['in_the_papers_setting']} | **{v['verdict']}** | "
            f"{v['ratio_min']:.3f}-{v['ratio_max']:.3f} | {worse} |"
        )
    lines += [
        "",
        "| condition | road | BD ratio | ISE ratio | IACA ratio | SMC BD [m] | SMC+NDOB BD [m] | lock above 15 km/h "
        "SMC / SMC+NDOB [s] |",
    ]
    lines.append("| --- | --- | --- | --- | --- | --- | --- | --- |")
    for c in data["cells"]:
        ratios = " | ".join("-" if c[f"ratio_{k}"] is None else f"{c[f'ratio_{k}']:.4f}" for k, _, _ in CONCLUSIONS)
        locks = f"{c['locked']['smc']:.3f} / {c['locked']['smc-ndob']:.3f}"
        lines.append(
            f"| {c['condition']} | {c['road']} | {ratios} | {c['smc_bd_m']:.3f} | {c['ndob_bd_m']:.3f} | {locks} |"
        )
    lines += ["", "Conditions: " + "; ".join(f"`{c['name']}` {c['what']}" for c in data["conditions"]) + ".", ""]
    return "\n".join(lines)


def figure(data: dict, path: str) -> None:
    """The three ratios per condition and road, with 1 (no difference) marked."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cells = data["cells"]
    labels = [f"{c['condition']}\n{c['road']}" for c in cells]
    fig, ax = plt.subplots(figsize=(11, 3.8))
    width = 0.27
    for k, (key, name, _) in enumerate(CONCLUSIONS):
        xs = [i + (k - 1) * width for i in range(len(cells))]
        ax.bar(xs, [c[f"ratio_{key}"] or 0.0 for c in cells], width, label=name)
    ax.axhline(1.0, color="k", lw=0.8)
    ax.set_xticks(range(len(cells)), labels, fontsize=7)
    ax.set_ylabel("SMC+NDOB over SMC")
    ax.set_title("Do the paper's conclusions survive? (below 1: the observer is better)")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
