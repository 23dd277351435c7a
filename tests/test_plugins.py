"""A controller of the user's own, from outside the package: named as a file's class, a
module's class or an installed plug-in's name, it runs through every command that names a
controller; the built-in controllers come through the same entry-point group; a name that
does not load, or parameters it does not declare, are one line and exit 2."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from importlib.metadata import entry_points
from pathlib import Path

import pyarrow.parquet as pq
import pytest
from netns import ABS_HIL, GROUP, in_netns, needs_netns

from abs_hil.cli import main
from abs_hil.controllers import CONTROLLERS, available, controller_class, label, normalise
from abs_hil.controllers.registry import GROUP as ENTRY_POINTS

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = ROOT / "examples" / "controllers"
THRESHOLD = f"{EXAMPLES / 'threshold.py'}:Threshold"
PID = f"{EXAMPLES / 'pid_slip.py'}:PidSlip"

#: A controller written outside the checkout: the driver's torque, but never more than each
#: wheel's share of what the estimated load can carry at mu 0.9 (a crude open-loop limiter).
GENTLE = """
from dataclasses import dataclass

from abs_hil.api import BrakeCommand, Controller, parameter


class Gentle(Controller):
    name = "gentle"

    @dataclass(frozen=True)
    class Params:
        mu: float = parameter(0.9, 0.1, 1.2)

    def control(self, m, estimate, caps):
        r = self.config.r_eff_m
        limit = [self.params.mu * fz * r for fz in estimate.fz]
        return BrakeCommand(tuple(min(d, c, l) for d, c, l in zip(m.driver_torque, caps, limit)))
"""


@pytest.fixture(scope="module")
def outside(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A folder outside the checkout with the package ``myabs`` (its ``law.Gentle``) and an
    installed distribution's metadata that registers it as the plug-in ``gentle``."""
    root = tmp_path_factory.mktemp("outside")
    (root / "myabs").mkdir()
    (root / "myabs" / "__init__.py").write_text("")
    (root / "myabs" / "law.py").write_text(GENTLE)
    info = root / "myabs_plugin-1.2.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: myabs-plugin\nVersion: 1.2\n")
    (info / "entry_points.txt").write_text(f"[{ENTRY_POINTS}]\ngentle = myabs.law:Gentle\n")
    return root


def abs_hil(*args: str, path: Path | None = None, timeout: float = 600) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(str(p) for p in (path, ROOT) if p)}
    return subprocess.run(
        [sys.executable, "-m", "abs_hil", *args], capture_output=True, text=True, cwd=ROOT, env=env, timeout=timeout
    )


def summary_of(p: subprocess.CompletedProcess) -> dict:
    assert p.returncode == 0, p.stderr[-2000:]
    return json.loads(p.stdout)


def test_the_built_in_controllers_register_through_the_entry_point_group() -> None:
    found = {ep.name: ep for ep in entry_points(group=ENTRY_POINTS)}
    for name, cls in CONTROLLERS.items():
        assert found[name].load() is cls and controller_class(name) is cls
    assert {a.name: a.source for a in available()} == dict.fromkeys(CONTROLLERS, "built-in")


def test_an_installed_plugin_is_listed_and_runs_by_its_name(outside: Path) -> None:
    listed = summary_of(abs_hil("controllers", "--format", "json", path=outside))
    assert {"name": "gentle", "source": "installed (myabs-plugin 1.2)", "target": "myabs.law:Gentle"} in listed
    text = abs_hil("controllers", path=outside).stdout
    assert "gentle" in text and "installed (myabs-plugin 1.2)" in text and "smc-ndob" in text
    s = summary_of(abs_hil("simulate", "--algo", "gentle", "--format", "json", path=outside))
    assert s["controller"] == "gentle" and s["reached_exit"] and s["params"] == {"mu": 0.9}


def test_a_file_path_travels_absolute_and_a_name_unchanged(tmp_path: Path) -> None:
    assert normalise("x/law.py:Law", tmp_path) == f"{tmp_path / 'x' / 'law.py'}:Law"
    assert normalise("smc") == "smc" and normalise("pkg.mod:Law") == "pkg.mod:Law"
    assert label(THRESHOLD) == "threshold" and label("smc-ndob") == "smc-ndob"


@pytest.mark.parametrize("algo", [THRESHOLD, PID])
def test_the_examples_brake_better_than_locked_wheels_offline_and_over_the_bus(algo: str) -> None:
    """Each template stops short of the locked-wheel stop on the paper's dry road, offline
    and in lockstep on the virtual bus, with the same figures (the bus quantises)."""
    locked = summary_of(abs_hil("simulate", "--algo", "none", "--format", "json"))
    offline = summary_of(abs_hil("simulate", "--algo", algo, "--format", "json"))
    bus = summary_of(abs_hil("run", "--algo", algo, "--no-log", "--format", "json"))
    for s in (offline, bus):
        assert s["reached_exit"] and s["lock_above_15kmh_s"] < 0.1
        assert s["bd_m"] < locked["bd_m"], (s["bd_m"], locked["bd_m"])
    assert abs(bus["bd_m"] - offline["bd_m"]) < 0.01 * offline["bd_m"]
    assert bus["controller_node"]["algo"] == algo and bus["controller_node"]["user_code_errors"] == {}


def test_a_module_outside_the_checkout_runs_and_takes_its_parameters(outside: Path, tmp_path: Path) -> None:
    params = tmp_path / "gentle.yaml"
    params.write_text("mu: 0.3\n")
    by_module = summary_of(abs_hil("simulate", "--algo", "myabs.law:Gentle", "--format", "json", path=outside))
    by_file = summary_of(abs_hil("simulate", "--algo", f"{outside}/myabs/law.py:Gentle", "--format", "json"))
    assert by_module["bd_m"] == by_file["bd_m"] and by_module["params"] == {"mu": 0.9}
    weak = summary_of(
        abs_hil(
            "simulate", "--algo", "myabs.law:Gentle", "--algo-params", str(params), "--format", "json", path=outside
        )
    )
    assert weak["params"] == {"mu": 0.3} and weak["bd_m"] > by_module["bd_m"]  # it brakes at a third of the road


def test_compliance_runs_a_file_controller(tmp_path: Path) -> None:
    p = abs_hil(
        "compliance",
        "--algo",
        THRESHOLD,
        "--procedure",
        "lock",
        "--workers",
        "0",
        "--out",
        str(tmp_path),
        "--format",
        "json",
    )
    s = json.loads(p.stdout) if p.stdout else {}
    assert p.returncode in (0, 1) and s.get("verdict") in ("PASS", "FAIL"), p.stderr[-2000:]
    assert s["rows"] and (tmp_path / "compliance.md").is_file()


def test_a_two_worker_sweep_runs_a_controller_named_relative_to_its_spec(tmp_path: Path) -> None:
    """The spec names the file relative to itself; the workers (processes of an embedded
    LocalCluster) load it by its absolute path, with the spec's parameters file."""
    (tmp_path / "law.py").write_text(GENTLE)
    (tmp_path / "gentle.yaml").write_text("mu: 0.5\n")
    spec = tmp_path / "spec.yaml"
    spec.write_text(
        "name: plug\nseed: 3\nsamples: 4\ncontroller: law.py:Gentle\nalgo_params: gentle.yaml\n"
        "scenarios: [high_mu, low_mu]\nparameters:\n  road.mu: {uniform: [0.3, 1.0]}\n"
    )
    p = abs_hil("sweep", str(spec), "--workers", "2", "--out", str(tmp_path / "out"), "--format", "json")
    s = summary_of(p)
    assert s["computed"] == 8 and s["failed"] == 0 and s["errors"] == 0, s
    rows = pq.read_table(tmp_path / "out" / "runs").to_pylist()
    assert len(rows) == 8 and all(f"--algo {tmp_path / 'law.py'}:Gentle" in r["command"] for r in rows)
    assert all(f"--algo-params {tmp_path / 'gentle.yaml'}" in r["command"] for r in rows)


@needs_netns
def test_two_processes_over_udp_multicast_run_a_file_controller_as_the_virtual_bus_does() -> None:
    """Plant and controller each their own process: the controller process loads the file by
    the absolute path the command line was given; lockstep, so the stop is the virtual bus's."""
    p = in_netns(f"{ABS_HIL} run --interface udp_multicast --channel {GROUP} --algo {PID} --no-log --format json")
    bus = summary_of(p)
    virtual = summary_of(abs_hil("run", "--algo", PID, "--no-log", "--format", "json"))
    assert bus["controller_node"]["algo"] == PID and bus["controller_node"]["params"]["target_slip"] == 0.1
    assert bus["bd_m"] == virtual["bd_m"] and bus["reached_exit"]


@needs_netns
def test_one_fault_case_runs_a_file_controller(tmp_path: Path) -> None:
    p = abs_hil("faults", "--algo", PID, "--only", "baseline", "--out", str(tmp_path), "--format", "json", timeout=900)
    assert p.stdout, p.stderr[-3000:]
    (row,) = json.loads(p.stdout)
    assert row["fault"] == "baseline" and p.returncode in (0, 1), p.stderr[-3000:]
    controller = json.loads(next(tmp_path.rglob("*controller*.json")).read_text())
    assert controller["algo"] == PID and controller["user_code_errors"] == {}


BAD_FILES = {
    "missing.py": "class Other:\n    pass\n",
    "raises.py": "raise RuntimeError('broken at import')\n",
    "nostep.py": "class NoStep:\n    def control(self, m, e, caps):\n        return None\n",
    "abstract.py": "from abs_hil.api import Controller\n\n\nclass NoControl(Controller):\n    name = 'x'\n",
    "ctor.py": "from abs_hil.api import Controller\n\n\nclass Ctor(Controller):\n"
    "    def __init__(self, config):\n        raise OSError('no licence')\n\n"
    "    def control(self, m, e, caps):\n        return None\n",
}


@pytest.fixture
def bad(tmp_path: Path) -> Path:
    for name, text in BAD_FILES.items():
        (tmp_path / name).write_text(text)
    (tmp_path / "unknown.yaml").write_text("slip_hold: 0.1\nslip_dmp: 0.2\n")
    (tmp_path / "text.yaml").write_text("slip_hold: fast\n")
    (tmp_path / "list.yaml").write_text("- 1\n- 2\n")
    return tmp_path


@pytest.mark.parametrize("command", ["simulate", "run", "controller", "compliance", "faults", "tune"])
@pytest.mark.parametrize(
    ("argv", "says"),
    [
        (("--algo", "nosuchmod:X"), "no module named 'nosuchmod'"),
        (("--algo", "{tmp}/missing.py:Missing"), "has no 'Missing'"),
        (("--algo", "{tmp}/none.py:X"), "no such file"),
        (("--algo", "{tmp}/raises.py:X"), "failed to import: RuntimeError: broken at import"),
        (("--algo", "{tmp}/nostep.py:NoStep"), "not a controller class"),
        (("--algo", "{tmp}/abstract.py:NoControl"), "does not define control()"),
        (("--algo", "no-such-law"), "unknown controller 'no-such-law'"),
        (("--algo", "rule-based", "--algo-params", "{tmp}/unknown.yaml"), "slip_dmp: unknown key"),
        (("--algo", "rule-based", "--algo-params", "{tmp}/text.yaml"), "slip_hold: expected a finite number"),
        (("--algo", "rule-based", "--algo-params", "{tmp}/list.yaml"), "expected a mapping"),
        (("--algo", "rule-based", "--algo-params", "{tmp}/none.yaml"), "cannot read"),
        (("--algo", "smc", "--algo-params", "{tmp}/unknown.yaml"), "takes no parameters"),
    ],
)
def test_a_controller_that_does_not_load_is_one_line_and_exit_2(
    capfd: pytest.CaptureFixture, bad: Path, command: str, argv: tuple[str, ...], says: str
) -> None:
    if command == "tune" and "--algo-params" in argv:
        pytest.skip("tune takes its parameters file from the spec (algo_params:)")
    head = ["tune", "{spec}"] if command == "tune" else [command]
    spec = bad / "spec.yaml"
    spec.write_text("name: s\nseed: 1\nscenarios: [high_mu]\n")
    args = [a.replace("{tmp}", str(bad)).replace("{spec}", str(spec)) for a in (*head, *argv)]
    assert main(args) == 2
    err = capfd.readouterr().err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1 and says in err, err


def test_a_constructor_that_raises_is_one_line_and_exit_1(capfd: pytest.CaptureFixture, bad: Path) -> None:
    assert main(["simulate", "--algo", f"{bad}/ctor.py:Ctor"]) == 1
    err = capfd.readouterr().err
    assert err.strip() == "abs-hil simulate: Ctor.__init__ raised OSError: no licence", err


def test_a_sweep_spec_naming_a_controller_that_does_not_load_is_one_line(capfd, bad: Path) -> None:
    spec = bad / "spec.yaml"
    spec.write_text("name: s\nseed: 1\ncontroller: raises.py:X\nscenarios: [high_mu]\n")
    assert main(["sweep", str(spec), "--workers", "0"]) == 2
    err = capfd.readouterr().err
    assert "controller:" in err and "failed to import: RuntimeError" in err and len(err.strip().splitlines()) == 1


def test_tune_searches_a_plugins_declared_parameters(tmp_path: Path) -> None:
    """Over the two slips it names, within their declared ranges, from their defaults; the best
    file gives every parameter, and ``--algo-params`` runs it."""
    spec = tmp_path / "tune.yaml"
    spec.write_text(
        "name: t\nseed: 5\nscenarios: [high_mu, low_mu]\n"
        "tune: {objective: bd_ratio, params: [slip_release, slip_apply], trials: 4}\n"
    )
    out = tmp_path / "out"
    p = abs_hil("tune", str(spec), "--algo", THRESHOLD, "--workers", "2", "--out", str(out), "--format", "json")
    s = summary_of(p)
    trials = pq.read_table(out / "trials.parquet").to_pylist()
    assert len(trials) == 4 and trials[0]["slip_release"] == 0.14 and trials[0]["slip_apply"] == 0.06  # the start
    assert all(0.05 <= t["slip_release"] <= 0.30 and 0.01 <= t["slip_apply"] <= 0.20 for t in trials)
    assert len({t["slip_release"] for t in trials}) == 4  # searched, not repeated
    best = out / "best_params.yaml"
    rerun = summary_of(abs_hil("simulate", "--algo", THRESHOLD, "--algo-params", str(best), "--format", "json"))
    assert rerun["params"]["slip_release"] == s["best"]["slip_release"] and rerun["params"]["release_fraction"] == 0.0
    report = json.loads((out / "tune.json").read_text())
    assert [x["name"] for x in report["searched"]] == ["slip_release", "slip_apply"] and not report["log_scale"]


def test_the_rule_based_abs_is_tunable_and_a_law_without_either_is_refused(tmp_path: Path, capfd) -> None:
    from abs_hil.tools.sweep.spec import load_spec
    from abs_hil.tools.sweep.tune import parse_tune

    spec_file = tmp_path / "tune.yaml"
    spec_file.write_text("name: t\nseed: 5\nscenarios: [high_mu]\ntune: {objective: bd_ratio}\n")
    ts = parse_tune(load_spec(str(spec_file)), "rule-based")
    assert len(ts.names) == 9 and ts.start[ts.names.index("slip_hold")] == 0.12 and not ts.gains
    assert main(["tune", str(spec_file), "--algo", "none", "--workers", "0"]) == 2
    assert "none has no gains and no parameter ranges to tune" in capfd.readouterr().err


def test_a_sweep_draws_a_controllers_own_parameter_and_each_row_reproduces(tmp_path: Path) -> None:
    from abs_hil.tools.sweep.engine import run_one
    from abs_hil.tools.sweep.spec import load_spec

    spec_file = tmp_path / "spec.yaml"
    spec_file.write_text(
        "name: p\nseed: 2\nsamples: 2\ncontroller: rule-based\nscenarios: [low_mu]\n"
        "parameters:\n  param.slip_hold: {uniform: [0.08, 0.14]}\n"
    )
    spec = load_spec(str(spec_file))
    row = run_one(spec, 1)
    assert "--param slip_hold=" in row["command"] and 0.08 <= row["param.slip_hold"] <= 0.14
    argv = [*row["command"].split()[1:], "--format", "json"]
    again = summary_of(abs_hil(*argv))
    assert (
        again["bd_m"] == pytest.approx(row["bd_m"], abs=1e-4) and again["params"]["slip_hold"] == row["param.slip_hold"]
    )
    spec_file.write_text(spec_file.read_text().replace("slip_hold", "slip_hld"))
    with pytest.raises(Exception, match="slip_hld: unknown key"):
        load_spec(str(spec_file))


@pytest.mark.slow
def test_the_reports_matrix_takes_a_plugin_beside_the_built_in_ones(tmp_path: Path) -> None:
    p = abs_hil("report", "--only", "matrix", "--algo", THRESHOLD, "--out", str(tmp_path), "--format", "json")
    assert p.returncode == 0, p.stderr[-2000:]
    rows = json.loads((tmp_path / "matrix.json").read_text())
    mine = [r for r in rows if r["controller"] == THRESHOLD]
    assert len(mine) == len({r["scenario"] for r in rows}) * 3 * 2  # every scenario, actuator and inputs
    assert all(r["reached_exit"] for r in mine) and "| threshold | hydraulic |" in (tmp_path / "matrix.md").read_text()


#: Each command that names a controller, as a user types it (``{algo}``, ``{out}`` filled in);
#: what must hold of its output is judged below.
EVERY_COMMAND = {
    "simulate": ("simulate", "--algo", "{algo}", "--scenario", "low_mu", "--format", "json"),
    "run": ("run", "--algo", "{algo}", "--scenario", "low_mu", "--no-log", "--format", "json"),
    "compliance": (
        "compliance",
        "--algo",
        "{algo}",
        "--procedure",
        "lock",
        "--vehicle",
        "laden",
        "--workers",
        "0",
        "--out",
        "{out}",
        "--format",
        "json",
    ),
    "sweep": ("sweep", "{spec}", "--algo-free", "--workers", "2", "--out", "{out}", "--format", "json"),
    "tune": (
        "tune",
        "{spec}",
        "--algo",
        "{algo}",
        "--trials",
        "2",
        "--workers",
        "2",
        "--out",
        "{out}",
        "--format",
        "json",
    ),
    "benchmark": (
        "benchmark",
        "--algo",
        "{algo}",
        "--no-compliance",
        "--workers",
        "2",
        "--out",
        "{out}",
        "--format",
        "json",
    ),
}


@pytest.mark.slow
@pytest.mark.parametrize("command", list(EVERY_COMMAND))
@pytest.mark.parametrize("which", ["threshold", "pid", "outside"])
def test_every_example_and_a_controller_outside_the_checkout_run_through_every_command(
    tmp_path: Path, outside: Path, command: str, which: str
) -> None:
    """The templates and a file outside the checkout (its own parameters declared) through each
    command that names a controller; the bus's and the fault campaign's are above."""
    algo = {"threshold": THRESHOLD, "pid": PID, "outside": f"{outside}/myabs/law.py:Gentle"}[which]
    spec = tmp_path / "spec.yaml"
    spec.write_text(
        f"name: every\nseed: 4\nsamples: 2\ncontroller: {algo}\nscenarios: [low_mu]\n"
        "tune: {objective: bd_ratio, trials: 2}\n"
    )
    argv = [a.format(algo=algo, out=tmp_path / "out", spec=spec) for a in EVERY_COMMAND[command] if a != "--algo-free"]
    p = abs_hil(*argv)
    assert p.returncode in ((0, 1) if command == "compliance" else (0,)), p.stderr[-2000:]
    out = json.loads(p.stdout)
    if command in ("simulate", "run"):
        assert out["reached_exit"] and out["params"] is not None if command == "simulate" else out["reached_exit"]
    elif command == "compliance":
        assert out["verdict"] in ("PASS", "FAIL") and out["rows"]
    elif command == "sweep":
        assert out["computed"] == 2 and out["errors"] == 0
    elif command == "tune":
        assert (tmp_path / "out" / "best_params.yaml").is_file() and out["best"]["state"] == "complete"
    else:
        assert {r["controller"] for r in out["ranking"]} >= {algo} and not any(r["errors"] for r in out["ranking"])
