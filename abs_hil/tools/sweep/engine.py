"""The sweep engine: batches of runs as Dask tasks, one Parquet file per finished batch.

Each task runs a batch of stops in one worker process (numba's cached kernels loaded once
per worker, before the first batch). A batch's rows are written when its task finishes, to a temporary
file renamed into place, so a killed client leaves only whole batches behind and
``resume`` recomputes exactly the runs that no file holds. Dask reruns the tasks of a worker
that dies. Serially (``workers=0``) the same batches run in this process, without Dask.
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import json
import logging
import math
import os
import shlex
import time
from collections.abc import Iterable, Sequence
from contextlib import ExitStack
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pyarrow as pa
import pyarrow.parquet as pq
import yaml

from abs_hil.controllers.guard import ControllerError
from abs_hil.nodes.loop import RunConfig, simulate
from abs_hil.tools.sweep.spec import FLAG_COLUMNS, KPI_COLUMNS, Run, SweepSpec, excess
from plant_emulator.scenario import ScenarioError, load_scenario

RUNS_DIR = "runs"
SPEC_FILE = "spec.yaml"
#: A task's batch is at most this many stops (a few seconds of work: short enough that a lost
#: worker costs little, long enough that Dask's per-task overhead does not show).
MAX_BATCH = 25


class SweepError(Exception):
    """A sweep that cannot go on (its results folder, the scheduler); one line."""


def yaml_scalar(value: Any) -> str:
    """A value as YAML that reads back as exactly the same value (floats in full precision;
    ``1e-05`` written ``1.0e-05``, which YAML 1.1 reads as a float)."""
    if isinstance(value, float):
        text = repr(value)
        return text.replace("e", ".0e", 1) if "e" in text and "." not in text else text
    if isinstance(value, list | tuple):
        return "[" + ", ".join(yaml_scalar(v) for v in value) + "]"
    return yaml.safe_dump(value, default_flow_style=True).strip().removesuffix("\n...").strip()


def simulate_command(spec: SweepSpec, run: Run) -> str:
    """The ``abs-hil simulate`` command line that reproduces one run."""
    controller, actuator = run.values.get("controller", spec.controller), run.values.get("actuator", spec.actuator)
    args = ["abs-hil", "simulate", "--scenario", run.scenario, "--algo", controller, "--actuator", actuator]
    if spec.output:
        args += ["--output", spec.output]
    if spec.select_low:
        args.append("--select-low")
    if spec.truth_inputs:
        args.append("--truth-inputs")
    if spec.algo_params:
        args += ["--algo-params", spec.algo_params]
    for key, value in run.overrides.items():
        args += ["--set", f"{key}={yaml_scalar(value)}"]
    if "tire_model_error" in run.values:
        args += ["--tire-model-error", repr(float(run.values["tire_model_error"]))]
    if "gains" in run.values:
        args += ["--gains", ",".join(repr(float(g)) for g in run.values["gains"])]
    for name, value in run.algo_values:
        args += ["--param", f"{name}={value!r}"]
    return shlex.join(args)


def run_config(spec: SweepSpec, run: Run) -> RunConfig:
    """The offline loop's set-up for one run: the spec's controller, its drawn parameters."""
    values = run.values
    gains = values.get("gains")
    return RunConfig(
        controller=values.get("controller", spec.controller),
        actuator=values.get("actuator", spec.actuator),
        gains=None if gains is None else (float(gains[0]), float(gains[1])),
        tire_model_error=float(values.get("tire_model_error", 0.0)),
        output=spec.output,
        select_low_rear=spec.select_low,
        algo_params=spec.algo_params,
        algo_values=run.algo_values,
        truth_inputs=spec.truth_inputs,
    )


def estimate_errors_p99(summary: dict) -> dict[str, float | None]:
    """A run summary's estimate errors (relative p99 during ABS above 10 km/h) as two columns;
    None with truth inputs."""
    errors = summary.get("estimation") or {}
    return {
        "speed_error_p99": errors.get("speed", {}).get("rel_p99"),
        "load_error_p99": errors.get("wheel_load", {}).get("rel_p99"),
    }


def kpis_of(summary: dict) -> dict[str, Any]:
    """A run summary's KPIs and flags as table columns."""
    return {k: summary.get(k) for k in (*KPI_COLUMNS, *FLAG_COLUMNS)} | estimate_errors_p99(summary)


def judge(spec: SweepSpec, row: dict[str, Any]) -> dict[str, bool]:
    """Each criterion's verdict (a KPI the run does not have fails) and ``passed``, all of them."""
    verdicts = {}
    for kpi, op, limit in spec.criteria:
        value = row.get(kpi)
        verdicts[f"pass.{kpi}"] = value is not None and excess(op, limit, value) <= 0.0
    verdicts["passed"] = row.get("error") is None and all(verdicts.values())
    return verdicts


def _cell(value: Any, numeric: bool) -> Any:
    return value if numeric else json.dumps(value)


def run_one(spec: SweepSpec, index: int, trial: dict[str, Any] | None = None) -> dict[str, Any]:
    """One run's row: its index, scenario, parameters, KPIs, verdicts and command line. A run
    whose drawn values the scenario rejects (an unclipped normal drawn below zero) is a row with
    its error and no KPIs. ``trial``: a tuning trial's values (``gains``, ``param.NAME``), over
    whatever the spec says."""
    run = spec.run(index)
    if trial:
        run = Run(run.index, run.scenario, {**run.values, **trial})
    row: dict[str, Any] = {"run": index, "scenario": run.scenario}
    for p in spec.parameters():
        row[p.key] = _cell(run.values[p.key], p.numeric) if p.key in run.values else None
    try:
        scenario, cfg = load_scenario(run.scenario, run.overrides), run_config(spec, run)
        result = simulate(scenario, cfg)
        row |= kpis_of(result.summary()) | {"error": None}
        if spec.judges_against_locked():  # a second stop: only where judged
            locked = simulate(scenario, dataclasses.replace(cfg, controller="none", gains=None, select_low_rear=False))
            row["bd_over_locked"] = result.kpis.bd_m / locked.kpis.bd_m
    except (ScenarioError, ValueError, ControllerError) as exc:  # the run's values, or the law's own code
        row |= dict.fromkeys((*KPI_COLUMNS, *FLAG_COLUMNS)) | {"error": str(exc)}
    row |= judge(spec, row)
    row["command"] = simulate_command(spec, run)
    return row


def run_batch(spec: SweepSpec, indices: Sequence[int], trial: dict[str, Any] | None = None) -> list[dict]:
    """A task: the rows of a batch of runs, in one process."""
    return [run_one(spec, i, trial) for i in indices]


def schema(spec: SweepSpec) -> pa.Schema:
    """The result table's columns, the same for every batch (a column of a batch whose values
    are all missing keeps its type)."""
    fields = [pa.field("run", pa.int64()), pa.field("scenario", pa.string())]
    fields += [pa.field(p.key, pa.float64() if p.numeric else pa.string()) for p in spec.parameters()]
    fields += [pa.field(k, pa.float64()) for k in KPI_COLUMNS]
    fields += [pa.field(k, pa.bool_()) for k in FLAG_COLUMNS]
    fields += [pa.field("error", pa.string())]
    fields += [pa.field(f"pass.{kpi}", pa.bool_()) for kpi, _, _ in spec.criteria]
    fields += [pa.field("passed", pa.bool_()), pa.field("command", pa.string())]
    meta = {
        "abs_hil.spec": json.dumps(spec.name),
        "abs_hil.setup": json.dumps(setup_of(spec)),
        "abs_hil.parameters": json.dumps([p.key for p in spec.parameters()]),
        "abs_hil.criteria": json.dumps([list(c) for c in spec.criteria]),
    }
    return pa.schema(fields, metadata=meta)


def setup_of(spec: SweepSpec) -> dict[str, Any]:
    """What every run of the spec shares: the controller (unless it is drawn per run) and how
    it is set up."""
    drawn = {p.key for p in spec.parameters()}
    return {
        "controller": "drawn per run (its column)" if "controller" in drawn else spec.controller,
        "actuator": "drawn per run (its column)" if "actuator" in drawn else spec.actuator,
        "output": spec.output,
        "select_low": spec.select_low,
        "inputs": "truth inputs" if spec.truth_inputs else "estimated",
        "seed": spec.seed,
    }


def _canonical(data: Any) -> str:
    """A spec's YAML data as one text: equal texts, the same runs."""
    return json.dumps(data, sort_keys=True, default=str)


def spec_digest(spec: SweepSpec) -> str:
    """Identifies a spec's runs: the same digest, the same parameters run by run."""
    return hashlib.sha256(_canonical(spec.raw).encode()).hexdigest()[:16]


class ResultStore:
    """A sweep's results folder: ``spec.yaml`` (the spec as run) and ``runs/*.parquet``."""

    def __init__(self, out_dir: str | os.PathLike) -> None:
        self.dir = Path(out_dir)
        self.parts = self.dir / RUNS_DIR

    def open(self, spec: SweepSpec, resume: bool) -> None:
        """Make the folder ready for this spec: a new one, or (resume) one holding its runs."""
        spec_file = self.dir / SPEC_FILE
        has_runs = self.parts.is_dir() and any(self.parts.glob("*.parquet"))
        if spec_file.exists() or has_runs:
            if not resume:
                raise SweepError(f"{self.dir}: holds a sweep already (--resume completes it; or choose another --out)")
            try:
                stored = yaml.safe_load(spec_file.read_text(encoding="utf-8"))
            except (OSError, yaml.YAMLError) as exc:
                raise SweepError(f"{spec_file}: cannot read the spec it ran: {exc}") from None
            if _canonical(stored) != _canonical(spec.raw):
                raise SweepError(f"{self.dir}: holds a sweep of another spec (resume runs the spec it ran)")
        self.parts.mkdir(parents=True, exist_ok=True)
        for stale in self.parts.glob("*.tmp"):  # a batch being written when the client died
            stale.unlink()
        spec_file.write_text(yaml.safe_dump(spec.raw, sort_keys=False), encoding="utf-8")

    def _files(self) -> list[Path]:
        return sorted(self.parts.glob("*.parquet")) if self.parts.is_dir() else []

    def finished(self) -> set[int]:
        """The runs some batch file holds."""
        done: set[int] = set()
        for path in self._files():
            done.update(self._read(path, ["run"]).column("run").to_pylist())
        return done

    def write(self, rows: list[dict], table_schema: pa.Schema) -> None:
        """One finished batch, written whole or not at all."""
        first = rows[0]["run"]
        path = self.parts / f"runs-{first:08d}-{rows[-1]['run']:08d}.parquet"
        tmp = path.with_suffix(".tmp")
        pq.write_table(pa.Table.from_pylist(rows, schema=table_schema), tmp)
        os.replace(tmp, path)

    @staticmethod
    def _read(path: Path, columns: list[str] | None = None) -> pa.Table:
        try:
            return pq.read_table(path, columns=columns)
        except (OSError, pa.ArrowInvalid) as exc:
            raise SweepError(f"{path}: not a readable Parquet file ({exc}); remove it and --resume") from None

    def table(self) -> pa.Table:
        """Every finished run, in run order."""
        files = self._files()
        if not files:
            raise SweepError(f"{self.dir}: no results (run abs-hil sweep SPEC --out {self.dir})")
        table = pa.concat_tables([self._read(p) for p in files], promote_options="permissive")
        return table.sort_by("run")


def batches(indices: Sequence[int], workers: int) -> list[list[int]]:
    """Runs cut into tasks: about four per worker, at most MAX_BATCH runs each."""
    size = max(1, min(MAX_BATCH, math.ceil(len(indices) / max(1, 4 * workers))))
    return [list(indices[i : i + size]) for i in range(0, len(indices), size)]


@dataclass
class SweepOutcome:
    total_runs: int
    selected_runs: int
    already_done: int
    computed: int
    wall_s: float  # from the start to the last row written, the cluster's start included
    workers: int
    out_dir: str
    startup_s: float = 0.0  # of that, connecting to the cluster (starting an embedded one)


def local_cluster(workers: int | None = None):
    """An embedded Dask LocalCluster on 127.0.0.1: ``workers`` processes (one per core by
    default) of one thread each."""
    import dask
    from distributed import LocalCluster

    # a worker's statistical profiler samples its task thread every 10 ms for a dashboard we
    # do not serve: off (the worker processes inherit the setting)
    with dask.config.set({"distributed.worker.profile.enabled": False}):
        return LocalCluster(
            n_workers=workers or os.cpu_count() or 1,
            threads_per_worker=1,
            processes=True,
            host="127.0.0.1",
            dashboard_address="127.0.0.1:0",  # its HTTP server on any free local port (8787 may be taken)
            silence_logs=logging.ERROR,
            preload=["abs_hil.tools.sweep.worker"],
        )


def connect(scheduler: str | None, workers: int | None, stack: ExitStack):
    """A Dask client: on the scheduler at ``scheduler`` (tcp://HOST:PORT), or on an embedded
    LocalCluster of ``workers`` processes."""
    from distributed import Client

    if scheduler:
        try:
            return stack.enter_context(Client(scheduler, timeout="10s"))
        except (OSError, TimeoutError, ValueError) as exc:
            raise SweepError(f"cannot reach the Dask scheduler at {scheduler}: {exc}") from None
    return stack.enter_context(Client(stack.enter_context(local_cluster(workers))))


def warm_up(spec: SweepSpec) -> None:
    """A worker's first 50 ms of the spec's first run: numba's compiled kernels are loaded
    from its cache once per worker, before the timed batches."""
    run = spec.run(0)
    with contextlib.suppress(ScenarioError, ValueError):  # that run's row will say why
        simulate(load_scenario(run.scenario, {**run.overrides, "max_time_s": 0.05}), run_config(spec, run))


def worker_count(client) -> int:
    return max(1, len(client.scheduler_info().get("workers", {})))


def map_batches(
    client, spec: SweepSpec, work: Sequence[tuple[list[int], dict[str, Any] | None]], key: str
) -> Iterable[tuple[int, list[dict]]]:
    """Each task's place in ``work`` (batches of runs, each with a trial's values or None) and
    its rows, as tasks finish; Dask reruns a lost worker's tasks. With no client, the batches
    run here, one after the other."""
    if client is None:
        for k, (batch, trial) in enumerate(work):
            yield k, run_batch(spec, batch, trial)
        return
    from distributed import as_completed

    futures = {
        client.submit(run_batch, spec, batch, trial, key=f"{key}-{k}", pure=False): k
        for k, (batch, trial) in enumerate(work)
    }
    for future in as_completed(futures):
        try:
            rows = future.result()
        except Exception as exc:  # a task that raised: a defect, said in one line
            raise SweepError(f"a batch of runs failed on a worker: {type(exc).__name__}: {exc}") from None
        future.release()
        yield futures[future], rows


def run_sweep(
    spec: SweepSpec,
    out_dir: str,
    scheduler: str | None = None,
    workers: int | None = None,
    resume: bool = False,
    limit: int | None = None,
    progress: bool | None = True,
) -> SweepOutcome:
    """Run a spec's runs (``limit`` of them spread over it, ``SweepSpec.selected``) that the
    results folder does not hold yet; ``progress`` None shows the bar only on a terminal."""
    from tqdm import tqdm

    store = ResultStore(out_dir)
    store.open(spec, resume)
    chosen = spec.selected(limit)
    selected = len(chosen)
    done = store.finished() & set(chosen)
    todo = [i for i in chosen if i not in done]
    table_schema = schema(spec)
    start = time.perf_counter()
    startup_s = 0.0
    with ExitStack() as stack:
        client, n_workers = None, 1 if workers == 0 else 0
        if todo and workers != 0:
            client = connect(scheduler, workers, stack)
            n_workers = worker_count(client)
            client.run(warm_up, spec)
            startup_s = time.perf_counter() - start
        work = [(batch, None) for batch in batches(todo, n_workers)]
        hidden = None if progress is None else not progress
        bar = stack.enter_context(tqdm(total=len(todo), unit="run", disable=hidden, smoothing=0.1))
        for _, rows in map_batches(client, spec, work, f"abs-hil-sweep-{spec_digest(spec)}"):
            store.write(rows, table_schema)
            bar.update(len(rows))
    wall_s = time.perf_counter() - start
    return SweepOutcome(spec.total_runs, selected, len(done), len(todo), wall_s, n_workers, str(out_dir), startup_s)
