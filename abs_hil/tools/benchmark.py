"""The benchmark (docs/benchmark.md): a frozen, versioned set of stops and a documented cost,
so that a controller of one's own is compared with the built-in ones on exactly the same
stops, term by term.

The set (``SET_VERSION``): every shipped scenario on the ideal and the hydraulic actuator;
seeded variations with model error (road mu, mass, the controller's tyre model +-15 %, the
inertial sensor's noise, either actuator); a wheel sensor lost at 1 s; and the regulation's
procedures (the compliance suite, laden and unladen). Each stop is judged against the
locked-wheel stop (controller ``none``) on the same road, car and actuator, run once for all
controllers. The cost (``COST_VERSION``) is a sum of named terms, each a mean over the stops,
and the compliance failures; results of other versions are other numbers, and every output
states both versions.
"""

from __future__ import annotations

import hashlib
import json
import math
from collections.abc import Callable
from contextlib import ExitStack
from dataclasses import dataclass, field
from typing import Any

from abs_hil.controllers import label
from abs_hil.tools.progress import bar
from abs_hil.tools.sweep.engine import batches, connect, map_batches, spec_digest, warm_up, worker_count
from abs_hil.tools.sweep.spec import SweepSpec, parse_spec
from plant_emulator.scenario import load_scenario, shipped_scenarios

SET_VERSION = 1
COST_VERSION = 1
#: The built-in controllers every benchmark runs beside the ones it is given.
BASELINES = ("smc", "smc-ndob", "rule-based")
LOCKED = "none"


def _sets() -> dict[str, dict]:
    """The stops of the set, as sweep specs (frozen: a change is a new SET_VERSION)."""
    return {
        "nominal": {
            "seed": 1,
            "scenarios": shipped_scenarios(),
            "parameters": {"actuator": {"grid": ["ideal", "hydraulic"]}},
        },
        "varied": {
            "seed": 2026,
            "samples": 6,
            "scenarios": {
                "high_mu": {"road.mu": {"uniform": [0.8, 1.1]}},
                "low_mu": {"road.mu": {"uniform": [0.2, 0.4]}},
                "wet": {"road.mu": {"uniform": [0.5, 0.7]}},
                "split_mu": None,
            },
            "parameters": {
                "actuator": {"choice": ["ideal", "hydraulic"]},
                "vehicle.mass_kg": {"uniform": [1100, 1500]},
                "tire_model_error": {"uniform": [-0.15, 0.15]},
                "sensors.inertial.accel_noise_mps2": {"uniform": [0.02, 0.06]},
            },
        },
        "sensor_lost": {
            "seed": 3,
            "scenarios": ["high_mu", "low_mu"],
            "parameters": {
                "actuator": {"grid": ["ideal", "hydraulic"]},
                "faults": [{"t_s": 1.0, "sensor": "RL", "kind": "dropout"}],
            },
        },
    }


def set_digest() -> str:
    """What the set is, to the bit: its specs and the shipped scenarios' data. A change of
    either changes the stops, and must come with a new SET_VERSION (the test holds v1's)."""
    scenarios = {name: load_scenario(name).digest for name in shipped_scenarios()}
    text = json.dumps({"sets": _sets(), "scenarios": scenarios}, sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def specs(controller: str) -> dict[str, SweepSpec]:
    """The set's specs for one controller: the same seeds, so the same stops for every one."""
    return {
        name: parse_spec({**data, "name": f"benchmark-v{SET_VERSION}-{name}", "controller": controller})
        for name, data in _sets().items()
    }


@dataclass(frozen=True)
class Term:
    """One term of the cost: its name, what it measures, its unit and weight, and how a stop
    gives it (from the stop's row and the locked-wheel stop's)."""

    name: str
    what: str
    weight: float
    value: Callable[[dict, dict], float]


def _vs_locked(row: dict, locked: dict) -> float:
    if not row["reached_exit"] or row["bd_m"] is None:
        return 100.0  # a stop not reached is longer than any: at least 100 % (the not_stopped term adds)
    return 100.0 * max(0.0, row["bd_m"] / locked["bd_m"] - 1.0)


#: The cost, v1: a stop's cost is the weighted sum of its terms; the set's, their mean.
TERMS = (
    Term(
        "distance", "BD over the physical bound BD_min, % above 1", 1.0, lambda r, _: 100 * max(0.0, r["bd_ratio"] - 1)
    ),
    Term("vs_locked", "BD over the locked-wheel stop's, % above 1 (the first rule)", 2.0, _vs_locked),
    Term(
        "lock",
        "wheel lock above 15 km/h beyond 0.1 s, in s",
        20.0,
        lambda r, _: max(0.0, r["lock_above_15kmh_s"] - 0.1),
    ),
    Term("yaw", "heading deviation beyond 1 deg, in deg", 1.0, lambda r, _: max(0.0, r["heading_deviation_deg"] - 1.0)),
    Term(
        "chatter",
        "IACA per second of stop, in MN m/s",
        0.1,
        lambda r, _: r["iaca_nm"] / max(r["stop_time_s"], 1e-3) / 1e6,
    ),
    Term("not_stopped", "the exit speed not reached", 100.0, lambda r, _: 0.0 if r["reached_exit"] else 1.0),
)
#: Each failed criterion of the regulation suite adds this much.
COMPLIANCE_PENALTY = 5.0


def stop_cost(row: dict, locked: dict) -> dict[str, float]:
    """One stop's terms (weighted) and their total."""
    terms = {t.name: t.weight * t.value(row, locked) for t in TERMS}
    return {**terms, "total": sum(terms.values())}


@dataclass
class Score:
    """One controller's result: every stop's row and terms, the set's means, compliance."""

    controller: str
    stops: list[dict] = field(default_factory=list)
    compliance_failed: int | None = None
    compliance_applicable: int | None = None
    errors: list[str] = field(default_factory=list)

    @property
    def terms(self) -> dict[str, float]:
        """Each term's mean over the stops (weighted), the compliance term, and the total."""
        n = max(len(self.stops), 1)
        means = {t.name: sum(s["cost"][t.name] for s in self.stops) / n for t in TERMS}
        means["compliance"] = COMPLIANCE_PENALTY * (self.compliance_failed or 0)
        return {**means, "total": sum(means.values())}


def _rows(client, spec: SweepSpec, workers: int, shown) -> list[dict]:
    """Every run's row, in run order."""
    rows: dict[int, dict] = {}
    work = [(batch, None) for batch in batches(list(range(spec.total_runs)), workers)]
    for _, batch_rows in map_batches(client, spec, work, f"abs-hil-benchmark-{spec_digest(spec)}"):
        rows.update((r["run"], r) for r in batch_rows)
        shown.update(len(batch_rows))
    return [rows[i] for i in range(spec.total_runs)]


def total_stops() -> int:
    return sum(s.total_runs for s in specs(LOCKED).values())


def run_benchmark(
    controllers: list[str],
    scheduler: str | None = None,
    workers: int | None = None,
    compliance: Callable[[str, Any], tuple[int, int]] | None = None,
    progress: bool | None = False,
) -> tuple[list[Score], int]:
    """Score each controller (the baselines among them) on the set: the stops on the sweep
    engine (an embedded Dask cluster, ``scheduler``, or here with ``workers`` 0), the
    locked-wheel stops once; ``compliance(controller, client)`` gives (failed, applicable).
    Returns the scores and the number of workers."""
    everyone = [LOCKED, *dict.fromkeys(controllers)]
    scores = []
    with ExitStack() as stack:
        client = None if workers == 0 else connect(scheduler, workers, stack)
        parallel = worker_count(client) if client else 1
        if client is not None:
            client.run(warm_up, specs(LOCKED)["nominal"])
        shown = stack.enter_context(bar(total_stops() * len(everyone), "stop", progress))
        locked: dict[str, list[dict]] = {}
        for controller in everyone:
            score = Score(controller)
            for name, spec in specs(controller).items():
                rows = _rows(client, spec, parallel, shown)
                if controller == LOCKED:
                    locked[name] = rows
                    continue
                for row, ref in zip(rows, locked[name], strict=True):
                    if row["error"]:
                        score.errors.append(f"{name} run {row['run']}: {row['error']}")
                        continue
                    score.stops.append({"set": name, **row, "cost": stop_cost(row, ref), "locked_bd_m": ref["bd_m"]})
            if controller == LOCKED:
                continue
            if compliance is not None and not score.errors:  # a law that failed in a stop is not judged
                score.compliance_failed, score.compliance_applicable = compliance(controller, client)
            scores.append(score)
    return scores, parallel


def report(scores: list[Score], wall_s: float, workers: int) -> dict:
    """What benchmark.json holds: the versions, the cost's definition, each controller's terms
    and stops."""
    return {
        "benchmark": {
            "set_version": SET_VERSION,
            "set_digest": set_digest(),
            "cost_version": COST_VERSION,
            "stops": total_stops(),
        },
        "cost": {
            "terms": [{"name": t.name, "what": t.what, "weight": t.weight} for t in TERMS],
            "compliance_penalty": COMPLIANCE_PENALTY,
            "stop": "the weighted sum of the terms; the set: their means over its stops, plus the compliance term",
        },
        "wall_s": round(wall_s, 1),
        "workers": workers,
        "controllers": [
            {
                "controller": s.controller,
                "label": label(s.controller),
                "baseline": s.controller in BASELINES,
                "terms": {k: round(v, 4) for k, v in s.terms.items()},
                "compliance": {"failed": s.compliance_failed, "applicable": s.compliance_applicable},
                "errors": s.errors,
                "stops": [
                    {k: v for k, v in stop.items() if k in STOP_FIELDS} | {"cost": _rounded(stop["cost"])}
                    for stop in s.stops
                ],
            }
            for s in scores
        ],
    }


STOP_FIELDS = (
    "set",
    "run",
    "scenario",
    "bd_m",
    "locked_bd_m",
    "bd_ratio",
    "lock_above_15kmh_s",
    "heading_deviation_deg",
    "iaca_nm",
    "reached_exit",
    "command",
)


def _rounded(cost: dict[str, float]) -> dict[str, float]:
    return {k: round(v, 4) for k, v in cost.items()}


def markdown(data: dict) -> str:
    """benchmark.md: the versions, the ranking with every term, the cost's definition, and each
    controller's five costliest stops with the command that reproduces each."""
    b, terms = data["benchmark"], data["cost"]["terms"]
    ranked = sorted(data["controllers"], key=lambda c: c["terms"]["total"])
    names = [t["name"] for t in terms] + ["compliance"]
    lines = [
        f"# abs-hil benchmark v{b['set_version']} (cost v{b['cost_version']})",
        "",
        f"{b['stops']} stops per controller, each beside the locked-wheel stop; lower is better. "
        f"{data['wall_s']} s on {data['workers']} worker(s). Results of other versions are not comparable.",
        "",
        "| controller | total | " + " | ".join(names) + " | compliance failed | errors |",
        "| --- | --- |" + " --- |" * len(names) + " --- | --- |",
    ]
    for c in ranked:
        shown = c["label"] + (" (baseline)" if c["baseline"] else "")
        comp = c["compliance"]
        failed = "-" if comp["failed"] is None else f"{comp['failed']} of {comp['applicable']}"
        cells = " | ".join(f"{c['terms'][n]:.3f}" for n in names)
        lines.append(f"| {shown} | {c['terms']['total']:.3f} | {cells} | {failed} | {len(c['errors'])} |")
    lines += ["", "## The cost", "", "| term | what | weight |", "| --- | --- | --- |"]
    lines += [f"| {t['name']} | {t['what']} | {t['weight']:g} |" for t in terms]
    lines.append(
        f"| compliance | each failed criterion of the regulation suite | {data['cost']['compliance_penalty']:g} |"
    )
    lines += ["", f"A stop's cost is {data['cost']['stop']}.", ""]
    for c in ranked:
        worst = sorted(c["stops"], key=lambda s: -s["cost"]["total"])[:5]
        lines += [
            f"## {c['label']}: its costliest stops",
            "",
            "| set | scenario | cost | BD [m] | locked [m] | command |",
        ]
        lines.append("| --- | --- | --- | --- | --- | --- |")
        lines += [
            f"| {s['set']} | {s['scenario']} | {s['cost']['total']:.3f} | {_m(s['bd_m'])} | {_m(s['locked_bd_m'])} | "
            f"`{s['command']}` |"
            for s in worst
        ]
        lines += [f"- {e}" for e in c["errors"]] + [""]
    return "\n".join(lines)


def _m(value: float | None) -> str:
    return "-" if value is None or (isinstance(value, float) and math.isnan(value)) else f"{value:.2f}"


def figure(data: dict, path: str) -> None:
    """benchmark.png: each controller's cost, stacked by term."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ranked = sorted(data["controllers"], key=lambda c: c["terms"]["total"])
    names = [t["name"] for t in data["cost"]["terms"]] + ["compliance"]
    fig, ax = plt.subplots(figsize=(8, 0.6 * len(ranked) + 1.6))
    left = [0.0] * len(ranked)
    for name in names:
        widths = [c["terms"][name] for c in ranked]
        ax.barh([c["label"] for c in ranked], widths, left=left, label=name)
        left = [a + b for a, b in zip(left, widths, strict=True)]
    ax.set_xlabel(f"cost (benchmark v{data['benchmark']['set_version']}, cost v{data['benchmark']['cost_version']})")
    ax.invert_yaxis()
    ax.legend(fontsize=8, ncol=3)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def default_controllers(given: list[str]) -> list[str]:
    """The ones given, then the baselines not among them."""
    return [*dict.fromkeys(given), *(b for b in BASELINES if b not in given)]


def compliance_of(controller: str, client) -> tuple[int, int]:
    """(failed, applicable) of the controller's criteria in the regulation suite: every
    procedure, laden and unladen, on the hydraulic modulator with select-low at the rear, as
    ``abs-hil compliance`` runs it by default."""
    from abs_hil.nodes.loop import RunConfig
    from abs_hil.tools.compliance.procedures import PROCEDURES, OfflineRunner
    from abs_hil.tools.compliance.suite import run_suite
    from abs_hil.tools.compliance.vehicle import LOAD_STATES, load_vehicle_data

    data = load_vehicle_data()
    runner = OfflineRunner(
        data.base_scenario, RunConfig(controller=controller, actuator="hydraulic", select_low_rear=True)
    )
    return run_suite(data, list(PROCEDURES), list(LOAD_STATES), runner, client).judged()
