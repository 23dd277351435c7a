"""Gain tuning with Optuna: each trial's objective is a KPI over a sweep's variations (the
worst, or a stated quantile), trials evaluated in parallel on the sweep's Dask cluster.

The study is asked for as many trials as there are workers, their runs go out together,
and the trials are told in the order they were asked: with a seed, the same trials on the
same cluster size. The sweep's criteria are the study's constraints (a trial whose worst
run breaks one is infeasible); the first trial is the starting gains.
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
import uuid
from collections.abc import Callable
from contextlib import ExitStack
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NoReturn

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import yaml

from abs_hil.controllers import CONTROLLERS, controller_class
from abs_hil.controllers.base import controller_params
from abs_hil.controllers.params import tunable
from abs_hil.nodes.loop import default_gains
from abs_hil.tools.progress import bar
from abs_hil.tools.sweep.engine import batches, connect, map_batches, spec_digest, worker_count
from abs_hil.tools.sweep.spec import KPI_COLUMNS, PARAM_PREFIX, SpecError, SweepSpec, excess, is_number
from plant_emulator.scenario import load_scenario

_TUNE_KEYS = ("objective", "aggregate", "gains", "params", "start", "trials")
GAIN_NAMES = ("k_front", "k_rear")


@dataclass(frozen=True)
class TuneSpec:
    """The ``tune:`` section: what to minimise, over what, where to search."""

    objectives: tuple[str, ...]
    quantile: float | None  # None: the worst run (the maximum)
    names: tuple[str, ...]  # what is searched: k_front, k_rear (the gains), or the controller's parameters
    ranges: tuple[tuple[float, float], ...]
    start: tuple[float, ...]
    trials: int
    units: tuple[str, ...] = ("1/s", "1/s")
    gains: bool = True  # the sliding-mode gains (searched on a log scale), else the controller's Params

    @property
    def aggregate_label(self) -> str:
        return "max" if self.quantile is None else f"quantile {self.quantile:g}"

    def trial_values(self, values: dict[str, float]) -> dict[str, Any]:
        """A trial's values as a run takes them (run_one's ``trial``)."""
        if self.gains:
            return {"gains": [values["k_front"], values["k_rear"]]}
        return {f"{PARAM_PREFIX}{name}": values[name] for name in self.names}


def parse_tune(spec: SweepSpec, controller: str) -> TuneSpec:
    """The spec's ``tune:`` section for a controller with gains or declared parameters;
    SpecError (one line) if unusable."""

    def fail(key: str, why: str) -> NoReturn:
        raise SpecError(f"{spec.source}: {key}: {why}")

    cls = controller_class(controller)
    if not cls.uses_gains and not tunable(cls.Params):
        with_gains = ", ".join(n for n, c in CONTROLLERS.items() if c.uses_gains or tunable(c.Params))
        fail("--algo", f"{controller} has no gains and no parameter ranges to tune (as {with_gains} have)")
    if any(p.key == "controller" for p in spec.parameters()):
        fail("parameters.controller", "a tuning spec tunes one controller: give it --algo, not a parameter")
    raw = spec.raw.get("tune")
    if not isinstance(raw, dict):
        fail("tune", "missing: a tuning spec has tune: {objective, gains or params, ...}")
    for key in raw:
        if key not in _TUNE_KEYS:
            fail(f"tune.{key}", f"unknown key (expected one of: {', '.join(_TUNE_KEYS)})")
    objective = raw.get("objective", "bd_ratio")
    objectives = tuple(objective) if isinstance(objective, list) else (objective,)
    if not objectives or len(objectives) > 2 or len(set(objectives)) != len(objectives):
        fail("tune.objective", "expected a KPI, or a list of two KPIs (the Pareto front of both)")
    for kpi in objectives:
        if kpi not in KPI_COLUMNS:
            fail("tune.objective", f"unknown KPI {kpi!r} (expected one of: {', '.join(KPI_COLUMNS)})")
    aggregate = raw.get("aggregate", "max")
    quantile = None
    if isinstance(aggregate, dict) and set(aggregate) == {"quantile"}:
        quantile = aggregate["quantile"]
        if isinstance(quantile, bool) or not isinstance(quantile, (int, float)) or not 0.0 < quantile <= 1.0:
            fail("tune.aggregate.quantile", "expected a number in (0, 1]")
    elif aggregate != "max":
        fail("tune.aggregate", "expected max (the worst run) or {quantile: Q}")
    trials = raw.get("trials", 30)
    if isinstance(trials, bool) or not isinstance(trials, int) or trials < 1:
        fail("tune.trials", "expected a whole number >= 1")
    if cls.uses_gains:
        if "params" in raw:
            fail("tune.params", f"{controller} is tuned by its gains: give tune.gains")
        ranges, start = _gain_space(spec, controller, raw, fail)
        return TuneSpec(objectives, quantile, GAIN_NAMES, ranges, start, trials)
    if "gains" in raw:
        fail("tune.gains", f"{controller} has no gains: tune.params names its parameters")
    names, ranges, start, units = _param_space(spec, cls, raw, fail)
    return TuneSpec(objectives, quantile, names, ranges, start, trials, units, gains=False)


def _bounds(value: Any, where: str, fail: Callable[[str, str], NoReturn], positive: bool) -> tuple[float, float]:
    if not (
        isinstance(value, list)
        and len(value) == 2
        and all(isinstance(b, (int, float)) and not isinstance(b, bool) for b in value)
        and (value[0] > 0.0 if positive else -math.inf < value[0])
        and value[0] < value[1] < math.inf
    ):
        fail(where, "expected [low, high] with " + ("0 < low < high" if positive else "low < high"))
    return float(value[0]), float(value[1])


def _gain_space(spec: SweepSpec, controller: str, raw: dict, fail: Callable[[str, str], NoReturn]):
    """The gains' ranges [1/s] and the start (the controller's own gains unless stated)."""
    gains = raw.get("gains")
    if not (isinstance(gains, dict) and set(gains) == {"front", "rear"}):
        fail("tune.gains", "expected {front: [low, high], rear: [low, high]} in 1/s")
    ranges = tuple(_bounds(gains[axle], f"tune.gains.{axle}", fail, True) for axle in ("front", "rear"))
    first_scenario = load_scenario(spec.scenarios[0][0])
    start = raw.get("start", list(default_gains(first_scenario, controller)))
    if not (isinstance(start, list) and len(start) == 2 and all(isinstance(g, (int, float)) for g in start)):
        fail("tune.start", "expected [K_front, K_rear]")
    for (low, high), gain, axle in zip(ranges, start, ("front", "rear"), strict=True):
        if not low <= gain <= high:
            fail("tune.start", f"the {axle} gain {gain:g} is outside tune.gains.{axle} [{low:g}, {high:g}]")
    return ranges, (float(start[0]), float(start[1]))


def _param_space(spec: SweepSpec, cls: type, raw: dict, fail: Callable[[str, str], NoReturn]):
    """The controller's parameters to search: ``tune.params`` (a list of names, searched over
    their declared ranges, or a mapping name: [low, high]), by default every one that declares
    a range; the start is what the spec's algo_params (or the defaults) set, unless stated."""
    declared = tunable(cls.Params)
    chosen = raw.get("params", list(declared))
    if isinstance(chosen, list):
        chosen = dict.fromkeys(chosen)
    if not isinstance(chosen, dict) or not chosen:
        fail("tune.params", "expected a list of parameter names, or a mapping of name: [low, high]")
    ranges = []
    for name, bounds in chosen.items():
        if name not in declared:
            fail(f"tune.params.{name}", f"not a tunable parameter (expected one of: {', '.join(declared)})")
        if any(p.key == f"{PARAM_PREFIX}{name}" for p in spec.parameters()):
            fail(f"parameters.{PARAM_PREFIX}{name}", "the parameter is tuned: it cannot be drawn too")
        ranges.append(declared[name] if bounds is None else _bounds(bounds, f"tune.params.{name}", fail, False))
    names = tuple(chosen)
    defaults = dataclasses.asdict(controller_params(cls, spec.algo_params))
    start = raw.get("start", {n: defaults[n] for n in names})
    if not (isinstance(start, dict) and set(start) == set(names) and all(is_number(v) for v in start.values())):
        fail("tune.start", f"expected a number for each of: {', '.join(names)}")
    for name, (low, high) in zip(names, ranges, strict=True):
        if not low <= start[name] <= high:
            fail("tune.start", f"{name} {start[name]:g} is outside its range [{low:g}, {high:g}]")
    units = {f.name: f.metadata.get("unit", "") for f in dataclasses.fields(cls.Params)}
    return names, tuple(ranges), tuple(float(start[n]) for n in names), tuple(units[n] for n in names)


def aggregate(rows: list[dict], kpi: str, quantile: float | None) -> float | None:
    """A KPI over a trial's runs: the worst (largest) or a quantile; None if a run lacks it."""
    values = [r[kpi] for r in rows]
    if any(v is None for v in values):
        return None
    return float(max(values)) if quantile is None else float(np.quantile(values, quantile))


def constraint_values(spec: SweepSpec, rows: list[dict]) -> list[float]:
    """Each criterion as an Optuna constraint (<= 0 is feasible): its worst run's distance past its limit."""
    out = []
    for kpi, op, limit in spec.criteria:
        values = [r[kpi] for r in rows if r[kpi] is not None]
        out.append(math.inf if len(values) != len(rows) else max(excess(op, limit, v) for v in values))
    return out


@dataclass
class TuneOutcome:
    best: dict[str, Any]
    start: dict[str, Any]
    pareto: list[dict[str, Any]]
    trials: list[dict[str, Any]]
    workers: int
    wall_s: float
    runs_per_trial: int
    best_file: str = "best_gains.yaml"
    flag: str = "--gains"  # how the best file is used


def tune(
    spec: SweepSpec,
    controller: str,
    out_dir: str,
    trials: int | None = None,
    scheduler: str | None = None,
    workers: int | None = None,
    limit: int | None = None,
    progress: bool | None = False,
) -> TuneOutcome:
    """Tune ``controller``'s gains over the spec's runs (``limit`` of them spread over it); write the
    best gains (best_gains.yaml), the history (trials.parquet) and tune.md/tune.json
    (``progress``: a bar of the trials, tools/progress.py)."""
    import optuna

    spec = dataclasses.replace(spec, controller=controller)
    ts = parse_tune(spec, controller)
    n_trials = trials or ts.trials
    indices = spec.selected(limit)
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    study = optuna.create_study(
        directions=["minimize"] * len(ts.objectives), sampler=optuna.samplers.TPESampler(seed=spec.seed)
    )
    study.enqueue_trial(dict(zip(ts.names, ts.start, strict=True)))
    distributions = {
        name: optuna.distributions.FloatDistribution(low, high, log=ts.gains)
        for name, (low, high) in zip(ts.names, ts.ranges, strict=True)
    }
    history: list[dict[str, Any]] = []
    start_time = time.perf_counter()
    with ExitStack() as stack:
        client = None if workers == 0 else connect(scheduler, workers, stack)
        parallel = worker_count(client) if client else 1
        shown = stack.enter_context(bar(n_trials, "trial", progress))
        while len(history) < n_trials:
            asked = [study.ask(distributions) for _ in range(min(parallel, n_trials - len(history)))]
            results = _evaluate(client, spec, indices, [ts.trial_values(t.params) for t in asked], parallel)
            for trial, rows in zip(asked, results, strict=True):
                history.append(_tell(study, trial, spec, ts, rows))
                shown.update(1)
    return _finish(study, spec, ts, history, out_dir, parallel, time.perf_counter() - start_time, len(indices))


def _evaluate(
    client, spec: SweepSpec, indices: list[int], trials: list[dict[str, Any]], workers: int
) -> list[list[dict]]:
    """Every trial's rows in run order: all their runs at once, spread over the cluster (or, with
    no client, here one after the other)."""
    work = [(batch, t) for t in trials for batch in batches(indices, workers)]
    per_trial = len(work) // len(trials)
    rows: list[dict[int, dict]] = [{} for _ in trials]
    key = f"abs-hil-tune-{spec_digest(spec)}-{uuid.uuid4().hex[:12]}"
    for k, batch_rows in map_batches(client, spec, work, key):
        rows[k // per_trial].update((r["run"], r) for r in batch_rows)
    return [[r[i] for i in indices] for r in rows]


def _tell(study, trial, spec: SweepSpec, ts: TuneSpec, rows: list[dict]) -> dict[str, Any]:
    import optuna

    values = [aggregate(rows, kpi, ts.quantile) for kpi in ts.objectives]
    constraints = constraint_values(spec, rows)
    record = {
        "trial": trial.number,
        **{name: trial.params[name] for name in ts.names},
        **{kpi: v for kpi, v in zip(ts.objectives, values, strict=True)},
        "feasible": all(c <= 0.0 for c in constraints),
        "failed_runs": sum(not r["passed"] for r in rows),
    }
    if any(v is None for v in values):  # a run could not run: the trial tells nothing
        study.tell(trial, state=optuna.trial.TrialState.FAIL)
        record["state"] = "failed"
    else:
        for (kpi, _, _), value in zip(spec.criteria, constraints, strict=True):
            trial.set_constraint(kpi, value)
        study.tell(trial, values)
        record["state"] = "complete"
    return record


def _finish(study, spec, ts, history, out_dir, workers, wall_s, runs) -> TuneOutcome:
    done = [h for h in history if h["state"] == "complete"]
    if not done:
        raise SpecError(f"{spec.source}: no trial completed (every trial had a run that could not run)")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    feasible = [h for h in done if h["feasible"]]
    first = ts.objectives[0]
    if not feasible:  # no trial meets every criterion: the one that fails fewest runs
        best = min(done, key=lambda h: (h["failed_runs"], h[first], h["trial"]))
        pareto = []
    elif len(ts.objectives) == 1:
        best = min(feasible, key=lambda h: (h[first], h["trial"]))
        pareto = []
    else:
        front = {t.number for t in study.best_trials}
        pareto = sorted((h for h in done if h["trial"] in front), key=lambda h: h[first])
        best = pareto[0] if pareto else min(feasible, key=lambda h: h[first])
    start = history[0]
    label = f"{ts.aggregate_label} over {runs} runs"
    if ts.gains:
        best_file, use = "best_gains.yaml", "--gains FILE"
        best_yaml: dict[str, Any] = {"controller": spec.controller, "gains": [best["k_front"], best["k_rear"]]}
    else:  # every parameter, so that the file alone gives the controller what the trial ran with
        best_file, use = "best_params.yaml", "--algo-params FILE"
        tuned = tuple((n, best[n]) for n in ts.names)
        best_yaml = dataclasses.asdict(controller_params(controller_class(spec.controller), spec.algo_params, tuned))
    started = ", ".join(f"{start[k]:.6g}" for k in ts.objectives) if start["state"] == "complete" else "failed"
    header = (
        f"# abs-hil tune {spec.source}: trial {best['trial']} of {len(history)}, "
        + ", ".join(f"{k} {label} = {best[k]:.6g}" for k in ts.objectives)
        + f" (start {started})\n"
        + ("" if best["feasible"] else "# no trial met every criterion: this one failed the fewest runs\n")
        + f"# use with {use} (simulate, run, controller)\n"
    )
    (out / best_file).write_text(header + yaml.safe_dump(best_yaml, sort_keys=False), encoding="utf-8")
    pq.write_table(pa.Table.from_pylist(history), out / "trials.parquet")
    outcome = TuneOutcome(best, start, pareto, history, workers, wall_s, runs, best_file, use.split()[0])
    report = {
        "spec": spec.name,
        "controller": spec.controller,
        "searched": [
            {"name": n, "unit": u, "range": list(r)} for n, u, r in zip(ts.names, ts.units, ts.ranges, strict=True)
        ],
        "log_scale": ts.gains,
        "best_file": best_file,
        "objectives": list(ts.objectives),
        "aggregate": ts.aggregate_label,
        "runs_per_trial": runs,
        "workers": workers,
        "wall_s": round(wall_s, 3),
        "best": best,
        "start": start,
        "pareto": pareto,
        "trials": history,
    }
    (out / "tune.json").write_text(json.dumps(report, indent=2) + "\n", encoding="utf-8")
    (out / "tune.md").write_text(_markdown(report), encoding="utf-8")
    _plot(report, out)
    return outcome


def _markdown(report: dict) -> str:
    objectives, searched = report["objectives"], report["searched"]

    def row(h: dict) -> str:
        values = " | ".join("-" if h.get(k) is None else f"{h[k]:.6g}" for k in objectives)
        knobs = " | ".join(f"{h[s['name']]:.4g}" for s in searched)
        return (
            f"| {h['trial']} | {knobs} | {values} | "
            f"{'yes' if h['feasible'] else 'no'} | {h['failed_runs']} | {h['state']} |"
        )

    names = " | ".join(_axis_label(s) for s in searched)
    head = f"| trial | {names} | " + " | ".join(objectives) + " | feasible | failed runs | state |"
    rule = "| --- |" + " --- |" * (len(searched) + len(objectives)) + " --- | --- | --- |"
    lines = [
        f"# Tuning {report['controller']} on {report['spec']}",
        "",
        f"Objective: {', '.join(objectives)} ({report['aggregate']} over {report['runs_per_trial']} runs per trial), "
        f"minimised; the spec's criteria are constraints. {len(report['trials'])} trials on {report['workers']} "
        f"worker(s) in {report['wall_s']:.1f} s.",
        "",
        "## Best and start",
        "",
        head,
        rule,
        row(report["best"]),
        row(report["start"]),
    ]
    if report["pareto"]:
        lines += ["", "## Pareto front", "", head, rule, *(row(h) for h in report["pareto"])]
    lines += ["", "## Every trial", "", head, rule, *(row(h) for h in report["trials"])]
    lines += ["", "![history](tune.png)", ""]
    return "\n".join(lines)


def _axis_label(searched: dict) -> str:
    """``K_front [1/s]`` for a gain, ``slip_hold`` or ``reapply_hold_s [s]`` for a parameter."""
    name = {"k_front": "K_front", "k_rear": "K_rear"}.get(searched["name"], searched["name"])
    return f"{name} [{searched['unit']}]" if searched["unit"] else name


def _plot(report: dict, out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    done = [h for h in report["trials"] if h["state"] == "complete"]
    objectives = report["objectives"]
    fig, ax = plt.subplots(1, 2, figsize=(10, 3.6))
    first = objectives[0]
    ax[0].plot([h["trial"] for h in done], [h[first] for h in done], "o", ms=4, label="trial")
    best_so_far = np.minimum.accumulate([h[first] for h in done]) if done else []
    ax[0].step([h["trial"] for h in done], best_so_far, where="post", label="best so far")
    ax[0].set_xlabel("trial")
    ax[0].set_ylabel(f"{first} ({report['aggregate']})")
    ax[0].legend(fontsize=8)
    if len(objectives) == 2:
        ax[1].plot([h[objectives[0]] for h in done], [h[objectives[1]] for h in done], "o", ms=4, alpha=0.5)
        front = report["pareto"]
        ax[1].plot([h[objectives[0]] for h in front], [h[objectives[1]] for h in front], "r-o", ms=5, label="Pareto")
        ax[1].set_xlabel(objectives[0])
        ax[1].set_ylabel(objectives[1])
        ax[1].legend(fontsize=8)
    else:  # the first two searched values, coloured by the objective (one: against the objective)
        x, y = (report["searched"] * 2)[:2] if len(report["searched"]) == 1 else report["searched"][:2]
        one = x is y
        xs = [h[x["name"]] for h in done]
        ys = [h[first] for h in done] if one else [h[y["name"]] for h in done]
        sc = ax[1].scatter(xs, ys, c=[h[first] for h in done])
        fig.colorbar(sc, ax=ax[1], label=first)
        if report["log_scale"]:
            ax[1].set_xscale("log")
            ax[1].set_yscale("log")
        ax[1].set_xlabel(_axis_label(x))
        ax[1].set_ylabel(first if one else _axis_label(y))
    fig.tight_layout()
    fig.savefig(out / "tune.png", dpi=90)
    plt.close(fig)
