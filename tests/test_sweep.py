"""Sweeps on Dask: reproducible parameters, the same results serially and on any number of
workers, on a real scheduler with a worker killed, resumed after the client is killed; the
report; tuning; the spec's bad input."""

from __future__ import annotations

import dataclasses
import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pyarrow.parquet as pq
import pytest
import yaml
from hypothesis import given
from hypothesis import strategies as st

from abs_hil.cli import main
from abs_hil.cli.common import gains_file
from abs_hil.controllers import CONTROLLERS
from abs_hil.tools.sweep.engine import ResultStore, judge, run_batch, run_sweep, setup_of, yaml_scalar
from abs_hil.tools.sweep.spec import SpecError, parse_spec
from abs_hil.tools.sweep.tune import aggregate, parse_tune, tune
from plant_emulator.scenario import load_scenario

SPEC = {
    "name": "t",
    "seed": 11,
    "actuator": "ideal",
    "samples": 3,
    "scenarios": ["high_mu"],
    "parameters": {
        "road.mu": {"uniform": [0.8, 1.1]},
        "vehicle.mass_kg": {"normal": [1100, 80], "clip": [950, 1300]},
        "tire_model_error": {"grid": [-0.1, 0.1]},
        "sensors.wheel_speed.noise_rad_s": {"choice": [0.0, 0.05]},
    },
    "criteria": {"bd_ratio": {"max": 1.0016}, "max_lock_s": {"max": 0.15}},
}
BIN = Path(sys.executable).parent


def write_spec(tmp_path: Path, spec: dict, name: str = "spec.yaml") -> str:
    path = tmp_path / name
    path.write_text(yaml.safe_dump(spec, sort_keys=False), encoding="utf-8")
    return str(path)


def table_of(out: Path):
    return ResultStore(out).table()


# --- the spec -------------------------------------------------------------------------------


def test_the_same_seed_draws_the_same_parameters_and_runs_cross_the_grid() -> None:
    a, b = parse_spec(SPEC), parse_spec(json.loads(json.dumps(SPEC)))
    assert a.total_runs == 6  # one scenario x a grid of 2 x 3 samples
    runs = [a.run(i) for i in range(a.total_runs)]
    assert [r.values for r in runs] == [b.run(i).values for i in range(b.total_runs)]
    assert [r.values["tire_model_error"] for r in runs] == [-0.1] * 3 + [0.1] * 3
    assert len({r.values["road.mu"] for r in runs}) == 6  # drawn per run
    for r in runs:
        assert 0.8 <= r.values["road.mu"] < 1.1
        assert 950 <= r.values["vehicle.mass_kg"] <= 1300
        assert r.values["sensors.wheel_speed.noise_rad_s"] in (0.0, 0.05)
    other = parse_spec({**SPEC, "seed": 12})
    assert other.run(0).values["road.mu"] != runs[0].values["road.mu"]
    # a parameter's draws do not move when another parameter is added
    more = parse_spec({**SPEC, "parameters": {**SPEC["parameters"], "vehicle.cg_height_m": {"uniform": [0.4, 0.6]}}})
    assert [more.run(i).values["road.mu"] for i in range(6)] == [r.values["road.mu"] for r in runs]


def test_a_scenarios_own_parameters_override_the_common_ones_and_set_its_run_count() -> None:
    spec = parse_spec(
        {
            "seed": 1,
            "samples": 2,
            "scenarios": {"high_mu": {"road.mu": {"grid": [0.9, 1.0, 1.1]}}, "low_mu": None},
            "parameters": {"road.mu": {"uniform": [0.2, 0.4]}},
        }
    )
    assert spec.total_runs == 3 * 2 + 2
    assert [spec.run(i).scenario for i in range(8)] == ["high_mu"] * 6 + ["low_mu"] * 2
    assert [spec.run(i).values["road.mu"] for i in range(6)] == [0.9, 0.9, 1.0, 1.0, 1.1, 1.1]
    assert all(0.2 <= spec.run(i).values["road.mu"] < 0.4 for i in (6, 7))
    with pytest.raises(IndexError):
        spec.run(8)


@pytest.mark.parametrize(
    ("change", "names"),
    [
        ({"parameters": {"vehicle.mas_kg": {"uniform": [1, 2]}}}, "vehicle.mas_kg: unknown key"),
        ({"parameters": {"road.mu": {"gauss": [1, 2]}}}, "parameters.road.mu: expected one of uniform"),
        ({"parameters": {"road.mu": {"uniform": [1.0]}}}, "parameters.road.mu.uniform: expected [low, high]"),
        ({"parameters": {"road.mu": {"uniform": [1.0, 0.5]}}}, "low < high"),
        ({"parameters": {"road.mu": {"normal": [1.0, 0.0]}}}, "standard deviation must be positive"),
        ({"parameters": {"road.mu": {"grid": []}}}, "parameters.road.mu.grid: expected a non-empty list"),
        ({"parameters": {"road.mu": {"grid": [0.5, 0.5]}}}, "a grid lists each value once"),
        ({"parameters": {"road.mu": {"choice": [0.5, -1.0]}}}, "road.mu: must not be negative"),
        ({"parameters": {"tire_model_error": {"uniform": [-1.5, 0.1]}}}, "tire_model_error: a tyre model error"),
        ({"parameters": {"gains": {"choice": [[1, 2], [3]]}}}, "gains: gains are a pair"),
        ({"scenarios": ["no_such_road"]}, "scenarios.no_such_road: "),
        ({"scenarios": []}, "scenarios: expected a list"),
        ({"criteria": {"speed": {"max": 1}}}, "criteria.speed: unknown KPI"),
        ({"criteria": {"bd_ratio": {"below": 1}}}, "criteria.bd_ratio: expected {max: limit}"),
        ({"samples": 0}, "samples: expected a whole number >= 1"),
        ({"controller": "pid"}, "controller: unknown controller 'pid'"),
        (
            {"parameters": {"controller": {"choice": ["smc", "pid"]}}},
            "controller: unknown controller 'pid'",
        ),
        ({"controller": "nosuchmod:Law"}, "controller: no module named 'nosuchmod'"),
        ({"parameters": {"param.slip_hold": {"uniform": [0.1, 0.2]}}}, "param.slip_hold: controller SlidingModeNdob"),
        ({"colour": "red"}, "colour: unknown key"),
        ({"parameters": {"actuator": {"grid": ["ideal", "pneumatic"]}}}, "actuator: expected actuators among"),
    ],
)
def test_a_bad_spec_is_one_line_naming_its_key_and_exit_2(tmp_path: Path, capsys, change: dict, names: str) -> None:
    path = write_spec(tmp_path, {**SPEC, **change})
    assert main(["sweep", path, "--out", str(tmp_path / "out"), "--workers", "0"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and names in err and path in err, err
    assert not list((tmp_path / "out").glob("runs/*.parquet"))


def test_a_malformed_or_missing_spec_is_one_line_exit_2(tmp_path: Path, capsys) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text("seed: [1\n", encoding="utf-8")
    for path in (str(bad), str(tmp_path / "missing.yaml")):
        assert main(["sweep", path, "--workers", "0", "--out", str(tmp_path / "o")]) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and path in err


@given(st.floats(allow_nan=False, allow_infinity=False))
def test_a_value_written_for_the_command_line_reads_back_exactly(value: float) -> None:
    assert yaml.safe_load(yaml_scalar(value)) == value
    assert yaml.safe_load(yaml_scalar([value, [value, 1.0]])) == [value, [value, 1.0]]


def test_judge_applies_each_criterion_and_a_missing_kpi_fails() -> None:
    spec = parse_spec({**SPEC, "criteria": {"bd_ratio": {"max": 1.05}, "stop_time_s": {"min": 2.0}}})
    row = {"bd_ratio": 1.05, "stop_time_s": 1.99, "error": None}
    assert judge(spec, row) == {"pass.bd_ratio": True, "pass.stop_time_s": False, "passed": False}
    assert judge(spec, {"bd_ratio": None, "stop_time_s": 3.0, "error": None})["pass.bd_ratio"] is False
    assert judge(spec, {"bd_ratio": 1.0, "stop_time_s": 3.0, "error": None})["passed"] is True
    assert judge(spec, {"bd_ratio": 1.0, "stop_time_s": 3.0, "error": "x"})["passed"] is False


def test_a_drawn_value_the_scenario_rejects_is_a_row_with_its_error(tmp_path: Path, capsys) -> None:
    spec = {**SPEC, "samples": 8, "parameters": {"vehicle.cg_height_m": {"normal": [0.01, 0.05]}}}
    assert main(["sweep", write_spec(tmp_path, spec), "--out", str(tmp_path / "o"), "--workers", "0"]) == 0
    rows = table_of(tmp_path / "o").to_pylist()
    bad = [r for r in rows if r["error"]]
    assert bad and all("cg_height_m: must not be negative" in r["error"] for r in bad)
    assert all(r["bd_ratio"] is None and not r["passed"] for r in bad)
    good = [r for r in rows if not r["error"]]
    assert good and all(r["bd_ratio"] is not None for r in good)
    assert "could not run" in capsys.readouterr().out


# --- one run, reproduced ------------------------------------------------------------------


def test_each_rows_command_line_reproduces_its_kpis(tmp_path: Path, capsys) -> None:
    spec = parse_spec(SPEC)
    for row in run_batch(spec, [0, 4]):
        argv = row["command"].split()[1:]  # no value in these needs quoting
        assert main([*argv, "--format", "json"]) == 0
        summary = json.loads(capsys.readouterr().out)
        for kpi in ("bd_ratio", "bd_m", "iaca_nm", "max_lock_s", "ise", "heading_deviation_deg"):
            assert summary[kpi] == row[kpi], (kpi, row["command"])
        assert summary["tire_model_error"] == row["tire_model_error"]


def test_set_overrides_the_scenario_as_its_yaml_would(tmp_path: Path) -> None:
    text = Path(load_scenario("high_mu").source).read_text(encoding="utf-8")
    data = yaml.safe_load(text)
    data["road"]["mu"], data["vehicle"] = 0.85, {"mass_kg": 1234.5}
    edited = write_spec(tmp_path, data, "edited.yaml")
    overridden = load_scenario("high_mu", {"road.mu": 0.85, "vehicle.mass_kg": 1234.5})
    assert overridden == dataclasses.replace(load_scenario(edited), source=overridden.source)
    assert overridden != load_scenario("high_mu")


# --- serially, on 1 worker, on 2 workers: the same table ----------------------------------


def test_a_sweep_is_bit_for_bit_the_same_serially_and_on_one_and_two_workers(tmp_path: Path) -> None:
    spec = parse_spec(SPEC)
    tables = {}
    for workers in (0, 1, 2):
        out = tmp_path / f"w{workers}"
        outcome = run_sweep(spec, str(out), workers=workers, progress=False)
        assert (outcome.computed, outcome.workers) == (6, max(1, workers))
        tables[workers] = table_of(out)
    assert tables[0].num_rows == 6 and tables[0].column("run").to_pylist() == list(range(6))
    assert tables[0].equals(tables[1]) and tables[0].equals(tables[2])
    assert not all(tables[0].column("passed").to_pylist())  # the criterion judges: some runs fail it


def test_runs_limits_a_sweep_and_a_second_sweep_into_the_same_folder_needs_resume(tmp_path: Path, capsys) -> None:
    path, out = write_spec(tmp_path, SPEC), str(tmp_path / "o")
    assert main(["sweep", path, "--out", out, "--workers", "0", "--runs", "2", "--format", "json"]) == 0
    assert table_of(Path(out)).column("run").to_pylist() == [0, 3]  # spread over the spec's 6
    partial = json.loads(capsys.readouterr().out)
    assert (partial["selected_runs"], partial["computed"], partial["rows"]) == (2, 2, 2)  # reported as run
    assert main(["sweep", path, "--out", out, "--workers", "0"]) == 2
    assert "--resume" in capsys.readouterr().err
    assert main(["sweep", path, "--out", out, "--workers", "0", "--resume", "--format", "json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert (summary["already_done"], summary["computed"], summary["rows"]) == (2, 4, 6)
    other = write_spec(tmp_path, {**SPEC, "seed": 99}, "other.yaml")
    assert main(["sweep", other, "--out", out, "--workers", "0", "--resume"]) == 2
    assert "another spec" in capsys.readouterr().err


def test_a_partial_sweep_is_a_fair_sample_of_every_scenario() -> None:
    """--runs N spreads its runs over the spec, so a smoke test of a many-scenario spec runs
    each scenario, and the same N always selects the same runs (resume finds them)."""
    spec = parse_spec({**SPEC, "scenarios": ["high_mu", "low_mu", "wet"]})  # 18 runs, scenario by scenario
    assert spec.selected(3) == [0, 6, 12] and spec.selected(3) == spec.selected(3)
    names = [Path(spec.run(i).scenario).stem for i in spec.selected(6)]
    assert sorted(set(names)) == ["high_mu", "low_mu", "wet"] and len(names) == 6
    assert spec.selected() == list(range(18)) and spec.selected(100) == list(range(18))


def test_a_damaged_result_file_is_one_line_exit_2(tmp_path: Path, capsys) -> None:
    out = tmp_path / "o"
    run_sweep(parse_spec({**SPEC, "samples": 1}), str(out), workers=0, progress=False)
    part = next((out / "runs").glob("*.parquet"))
    part.write_bytes(part.read_bytes()[:100])
    resume = ["sweep", write_spec(tmp_path, {**SPEC, "samples": 1}), "--out", str(out), "--resume", "--workers", "0"]
    for argv in (["sweep-report", str(out)], resume):
        assert main(argv) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and part.name in err
    assert main(["sweep-report", str(tmp_path / "nothing")]) == 2


def test_an_unreachable_scheduler_is_one_line_exit_2(tmp_path: Path, capsys) -> None:
    port = free_port()  # nothing listens there
    argv = ["sweep", write_spec(tmp_path, SPEC), "--scheduler", f"tcp://127.0.0.1:{port}", "--out", str(tmp_path / "o")]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "cannot reach the Dask scheduler" in err


# --- the report ---------------------------------------------------------------------------


def test_the_report_counts_failures_lists_the_worst_runs_and_draws_its_figures(tmp_path: Path, capsys) -> None:
    out = tmp_path / "o"
    run_sweep(parse_spec(SPEC), str(out), workers=0, progress=False)
    rows = table_of(out).to_pylist()
    assert main(["sweep-report", str(out), "--worst", "3", "--format", "json"]) == 0
    report = json.loads(capsys.readouterr().out)
    failures = {f["criterion"]: f["failed"] for f in report["failures"]}
    assert failures["bd_ratio <= 1.0016"] == sum(r["bd_ratio"] > 1.0016 for r in rows) > 0
    assert failures["any"] == sum(not r["passed"] for r in rows)
    worst = report["worst"]["bd_ratio"]
    assert [w["bd_ratio"] for w in worst] == sorted((r["bd_ratio"] for r in rows), reverse=True)[:3]
    assert worst[0]["command"] == max(rows, key=lambda r: r["bd_ratio"])["command"]
    bd = report["distributions"]["high_mu"]["bd_ratio"]
    assert bd["n"] == 6 and bd["max"] == max(r["bd_ratio"] for r in rows) and bd["min"] <= bd["p50"] <= bd["max"]
    names = {Path(f).name for f in report["figures"]}
    assert {"hist.png", "kpi_vs_road.mu.png", "kpi_vs_tire_model_error.png"} <= names
    assert all((out / n).stat().st_size > 1000 for n in names)
    assert "## Worst runs by bd_ratio" in (out / "report.md").read_text(encoding="utf-8")


# --- a real scheduler and workers, killed -------------------------------------------------


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def start(argv: list[str], log: Path) -> subprocess.Popen:
    return subprocess.Popen(argv, stdout=log.open("w"), stderr=subprocess.STDOUT, start_new_session=True)


def wait_for(predicate, timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.1)


def kill(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()


LONG = {**SPEC, "samples": 30}  # 60 runs: long enough to kill something in the middle


@pytest.fixture(scope="module")
def serial_long(tmp_path_factory) -> object:
    out = tmp_path_factory.mktemp("serial")
    run_sweep(parse_spec(LONG), str(out), workers=0, progress=False)
    return table_of(out)


def parts(out: Path) -> list[Path]:
    return sorted((out / "runs").glob("*.parquet"))


@pytest.mark.slow
def test_a_worker_killed_mid_sweep_on_a_real_cluster_loses_no_run_and_duplicates_none(
    tmp_path: Path, serial_long
) -> None:
    port = free_port()
    address = f"tcp://127.0.0.1:{port}"
    scheduler = start(
        [str(BIN / "dask"), "scheduler", "--host", "127.0.0.1", "--port", str(port), "--no-dashboard"],
        tmp_path / "scheduler.log",
    )
    workers = [
        start(
            [
                str(BIN / "dask"),
                "worker",
                address,
                "--nthreads",
                "1",
                "--no-nanny",
                "--host",
                "127.0.0.1",
                "--no-dashboard",
            ],
            tmp_path / f"worker{k}.log",
        )
        for k in range(2)
    ]
    out = tmp_path / "o"
    client = None
    try:
        logs = [tmp_path / f"worker{k}.log" for k in range(2)]
        wait_for(lambda: all("Registered to:" in log.read_text() for log in logs), 60, "the workers")
        client = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "abs_hil",
                "sweep",
                write_spec(tmp_path, LONG),
                "--scheduler",
                address,
                "--out",
                str(out),
                "--format",
                "json",
            ],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        wait_for(lambda: parts(out) or client.poll() is not None, 120, "a first finished batch")
        assert client.poll() is None, "the sweep ended before a worker could be killed"
        kill(workers[0])
        stdout, stderr = client.communicate(timeout=300)
        assert client.returncode == 0, stderr
    finally:
        for proc in (*workers, scheduler):
            kill(proc)
        if client is not None and client.poll() is None:
            client.kill()
    summary = json.loads(stdout)
    assert summary["rows"] == 60 and summary["computed"] == 60
    table = table_of(out)
    assert table.column("run").to_pylist() == list(range(60))  # each run once
    assert table.equals(serial_long)


@pytest.mark.slow
def test_resume_after_the_client_is_killed_recomputes_no_finished_run(tmp_path: Path, serial_long) -> None:
    out, path = tmp_path / "o", write_spec(tmp_path, LONG)
    client = start(
        [sys.executable, "-m", "abs_hil", "sweep", path, "--workers", "2", "--out", str(out)], tmp_path / "client.log"
    )
    try:
        wait_for(lambda: len(parts(out)) >= 2 or client.poll() is not None, 180, "two finished batches")
        assert client.poll() is None, "the sweep ended before it could be killed"
    finally:
        kill(client)  # the client and its embedded cluster, at once
    before = {p.name: p.read_bytes() for p in parts(out)}
    done = set(table_of(out).column("run").to_pylist())
    assert 0 < len(done) < 60
    result = subprocess.run(
        [
            sys.executable,
            "-m",
            "abs_hil",
            "sweep",
            path,
            "--workers",
            "2",
            "--out",
            str(out),
            "--resume",
            "--format",
            "json",
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert result.returncode == 0, result.stderr
    summary = json.loads(result.stdout)
    assert (summary["already_done"], summary["computed"], summary["rows"]) == (len(done), 60 - len(done), 60)
    assert {p.name: p.read_bytes() for p in parts(out) if p.name in before} == before  # untouched
    table = table_of(out)
    assert table.column("run").to_pylist() == list(range(60))
    assert table.equals(serial_long)
    assert not list((out / "runs").glob("*.tmp"))


# --- tuning -------------------------------------------------------------------------------

TUNE = {
    "name": "tt",
    "seed": 3,
    "actuator": "ideal",
    "samples": 2,
    "scenarios": ["high_mu"],
    "parameters": {"road.mu": {"uniform": [0.9, 1.1]}},
    "tune": {"objective": "bd_ratio", "gains": {"front": [2, 100], "rear": [2, 100]}, "start": [2.5, 2.5], "trials": 5},
}


def test_tuning_improves_on_its_start_and_its_yaml_reproduces_the_best_trial(tmp_path: Path) -> None:
    spec = parse_spec(TUNE)
    outcome = tune(spec, "smc-ndob", str(tmp_path), workers=0)
    assert outcome.start["trial"] == 0 and (outcome.start["k_front"], outcome.start["k_rear"]) == (2.5, 2.5)
    assert outcome.best["bd_ratio"] < outcome.start["bd_ratio"]
    gains = gains_file(str(tmp_path / "best_gains.yaml"))
    assert gains == (outcome.best["k_front"], outcome.best["k_rear"])
    rows = run_batch(spec, range(spec.total_runs), {"gains": list(gains)})
    assert aggregate(rows, "bd_ratio", None) == outcome.best["bd_ratio"]
    history = pq.read_table(tmp_path / "trials.parquet").to_pylist()
    assert [h["trial"] for h in history] == list(range(5))
    assert min(h["bd_ratio"] for h in history) == outcome.best["bd_ratio"]


def test_tuning_two_objectives_on_two_workers_gives_a_pareto_front(tmp_path: Path, capsys) -> None:
    spec = {**TUNE, "tune": {**TUNE["tune"], "objective": ["bd_ratio", "iaca_nm"], "trials": 4}}
    path = write_spec(tmp_path, spec)
    out = tmp_path / "o"
    assert main(["tune", path, "--algo", "smc", "--workers", "2", "--out", str(out), "--format", "json"]) == 0
    result = json.loads(capsys.readouterr().out)
    front = result["pareto"]
    trials = json.loads((out / "tune.json").read_text())["trials"]
    assert len(trials) == 4 and front
    for h in trials:  # nothing off the front dominates a point on it
        for p in front:
            assert not (h["bd_ratio"] < p["bd_ratio"] and h["iaca_nm"] < p["iaca_nm"])
    # the written gains, given to simulate for each variation, give the best trial's worst BD ratio
    ratios = []
    for row in run_batch(parse_spec(spec), range(2)):
        argv = [*row["command"].split()[1:], "--algo", "smc", "--gains", str(out / "best_gains.yaml")]
        assert main([*argv, "--format", "json"]) == 0
        ratios.append(json.loads(capsys.readouterr().out)["bd_ratio"])
    assert max(ratios) == result["best"]["bd_ratio"]


@pytest.mark.parametrize(
    ("algo", "tune_section", "names"),
    [
        ("rule-based", TUNE["tune"], "tune.gains: rule-based has no gains: tune.params names its parameters"),
        ("none", TUNE["tune"], "none has no gains and no parameter ranges to tune"),
        ("rule-based", {"params": ["slip_hld"]}, "tune.params.slip_hld: not a tunable parameter"),
        ("rule-based", {"params": {"slip_hold": [0.2, 0.1]}}, "tune.params.slip_hold: expected [low, high]"),
        ("rule-based", {"params": ["slip_hold"], "start": {"slip_hold": 0.5}}, "tune.start: slip_hold 0.5 is outside"),
        ("smc", {**TUNE["tune"], "params": ["slip_hold"]}, "tune.params: smc is tuned by its gains"),
        ("smc", {**TUNE["tune"], "objective": "speed"}, "tune.objective: unknown KPI"),
        ("smc", {**TUNE["tune"], "gains": {"front": [0, 10], "rear": [1, 10]}}, "tune.gains.front"),
        ("smc", {**TUNE["tune"], "start": [200, 5]}, "tune.start: the front gain 200 is outside"),
        ("smc", {**TUNE["tune"], "aggregate": {"quantile": 1.5}}, "tune.aggregate.quantile"),
        ("smc", {**TUNE["tune"], "budget": 3}, "tune.budget: unknown key"),
    ],
)
def test_a_bad_tuning_spec_is_one_line_exit_2(tmp_path: Path, capsys, algo, tune_section, names) -> None:
    path = write_spec(tmp_path, {**TUNE, "tune": tune_section})
    assert main(["tune", path, "--algo", algo, "--workers", "0", "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and names in err, err


def test_a_gains_file_that_is_not_one_is_one_line_exit_2(tmp_path: Path, capsys) -> None:
    bad = tmp_path / "g.yaml"
    for text, why in (("gains: [1]\n", "expected a pair"), ("gains: [1, -2]\n", "positive"), ("[\n", "malformed")):
        bad.write_text(text, encoding="utf-8")
        assert main(["simulate", "--gains", str(bad)]) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and why in err, err


def test_parse_tune_defaults_to_the_controllers_own_gains() -> None:
    section = {k: v for k, v in TUNE["tune"].items() if k != "start"}
    ts = parse_tune(parse_spec({**TUNE, "tune": {**section, "gains": {"front": [1, 60], "rear": [1, 60]}}}), "smc")
    assert ts.start == CONTROLLERS["smc"].default_gains  # SMC's one set for every road
    with pytest.raises(SpecError, match="missing"):
        parse_tune(parse_spec({k: v for k, v in TUNE.items() if k != "tune"}), "smc")
    drawn = {**TUNE, "parameters": {"controller": {"choice": ["smc", "smc-ndob"]}}}
    with pytest.raises(SpecError, match=r"parameters\.controller: a tuning spec tunes one controller"):
        parse_tune(parse_spec(drawn), "smc")


def test_a_drawn_controller_runs_beside_locked_wheels_on_the_same_road() -> None:
    """The envelope's KPIs in a sweep: each run's controller drawn, its distance over the
    locked-wheel stop's on the same drawn road (a second stop, made only where a criterion
    asks for it), and its longest lock above 15 km/h."""
    from abs_hil.core.kpi import LOCK_JUDGED_ABOVE_MPS, longest_lock_above
    from abs_hil.nodes.loop import RunConfig, simulate

    spec = parse_spec(
        {
            "seed": 3,
            "samples": 4,
            "scenarios": {"low_mu": {"road.mu": {"uniform": [0.25, 0.35]}}},
            "parameters": {"controller": {"choice": ["smc", "smc-ndob", "rule-based"]}},
            "criteria": {"bd_over_locked": {"max": 1.0}, "lock_above_15kmh_s": {"max": 0.1}},
        }
    )
    rows = run_batch(spec, range(4))
    controllers = [json.loads(r["controller"]) for r in rows]  # a parameter that is no number: JSON
    assert len(set(controllers)) > 1
    for row, controller in zip(rows, controllers, strict=True):
        sc = load_scenario("low_mu", {"road.mu": row["road.mu"]})
        own = simulate(sc, RunConfig(controller=controller))
        locked = simulate(sc, RunConfig(controller="none"))
        assert row["bd_over_locked"] == own.kpis.bd_m / locked.kpis.bd_m
        s = own.series
        lock = longest_lock_above(s["t"], s["speed"], s["slip"], LOCK_JUDGED_ABOVE_MPS)
        assert row["lock_above_15kmh_s"] == round(lock, 4) == own.summary()["lock_above_15kmh_s"]
        assert row["pass.bd_over_locked"] == (row["bd_over_locked"] <= 1.0)
        assert f"--algo {controller}" in row["command"]
    assert "bd_over_locked" not in [k for k, _, _ in parse_spec({**SPEC}).criteria]
    plain = run_batch(parse_spec(SPEC), [0])[0]
    assert plain["bd_over_locked"] is None  # no criterion asks for it: no second stop
    assert setup_of(spec)["controller"] == "drawn per run (its column)"  # the report's header
    assert setup_of(parse_spec(SPEC))["controller"] == "smc-ndob"


@pytest.mark.slow
def test_ctrl_c_stops_a_sweep_in_one_clean_exit_and_keeps_what_finished(tmp_path: Path) -> None:
    """SIGINT to the sweep's process group, as a terminal's Ctrl-C sends it: exit 130, no
    traceback from the client or its workers, every finished batch kept for --resume."""
    out = tmp_path / "o"
    client = subprocess.Popen(
        [sys.executable, "-m", "abs_hil", "sweep", write_spec(tmp_path, LONG), "--workers", "2", "--out", str(out)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),  # as a shell's foreground job has it
    )
    try:
        wait_for(lambda: parts(out) or client.poll() is not None, 180, "a first finished batch")
        assert client.poll() is None, "the sweep ended before it could be interrupted"
        os.killpg(client.pid, signal.SIGINT)
        _, stderr = client.communicate(timeout=60)
    finally:
        kill(client)
    assert client.returncode == 130 and "Traceback" not in stderr, stderr
    done = table_of(out).column("run").to_pylist()
    assert 0 < len(done) < 60 and len(set(done)) == len(done)


def test_an_actuator_drawn_per_run_sets_the_plant_and_its_locked_wheel_stop() -> None:
    """``actuator`` as a parameter: each run's plant actuator and its line, and the locked-wheel
    stop a tuning objective of bd_over_locked asks for runs on that actuator too."""
    from abs_hil.nodes.loop import RunConfig, simulate

    raw = {
        "seed": 3,
        "controller": "smc",
        "scenarios": ["high_mu"],
        "parameters": {"actuator": {"grid": ["ideal", "lag"]}},
        "tune": {"objective": "bd_over_locked", "gains": {"front": [5, 300], "rear": [5, 300]}},
    }
    spec = parse_spec(raw)
    rows = run_batch(spec, range(2))
    sc = load_scenario("high_mu")
    for row, actuator in zip(rows, ("ideal", "lag"), strict=True):
        own = simulate(sc, RunConfig(controller="smc", actuator=actuator))
        locked = simulate(sc, RunConfig(controller="none", actuator=actuator))
        assert json.loads(row["actuator"]) == actuator and f"--actuator {actuator}" in row["command"]
        assert row["bd_m"] == own.summary()["bd_m"] and row["bd_over_locked"] == own.kpis.bd_m / locked.kpis.bd_m
    assert setup_of(spec)["actuator"] == "drawn per run (its column)"
