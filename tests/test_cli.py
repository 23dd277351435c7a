"""The abs-hil command as a user runs it: real processes, exit codes, one-line errors."""

from __future__ import annotations

import csv
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


#: The JSON keys the issue promises from simulate and run alike.
def readme_json_keys() -> set[str]:
    """The keys the README says simulate, run, plant and kpi share (its "Outputs and formats"),
    without the values it names in passing (``inputs`` is ``estimated`` or ``truth inputs``)."""
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    part = text[text.index("share the keys") : text.index("what a source cannot give")]
    return set(re.findall(r"`([a-z][a-z0-9_]*)`", part)) - {"estimated"}


#: What each command's JSON adds to the shared keys, as the README says.
README_EXTRA_KEYS = {"simulate": {"supervisor", "commands_refused", "params", "step_time"}, "kpi": {"log"}}


def abs_hil(*args: str, cwd: Path | None = None) -> subprocess.CompletedProcess:
    """The command as a user runs it (a run's log goes to a temporary folder unless cwd is given)."""
    if args and args[0] == "run" and cwd is None and "--log" not in args:
        args = (*args, "--no-log")
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.run(
        [sys.executable, "-m", "abs_hil", *args], capture_output=True, text=True, cwd=cwd or ROOT, env=env, timeout=300
    )


def test_simulate_json_has_the_promised_keys(tmp_path: Path) -> None:
    out, fig = tmp_path / "run.csv", tmp_path / "fig.png"
    p = abs_hil(
        "simulate",
        "--scenario",
        "high_mu",
        "--controller",
        "smc-ndob",
        "--format",
        "json",
        "--out",
        str(out),
        "--plot",
        str(fig),
    )
    assert p.returncode == 0, p.stderr
    summary = json.loads(p.stdout)
    assert set(summary) == readme_json_keys() | README_EXTRA_KEYS["simulate"]  # as the README lists them
    assert summary["scenario"] == "high_mu" and summary["controller"] == "smc-ndob"
    assert len(summary["ise_per_wheel"]) == 4
    with out.open() as fh:
        rows = list(csv.DictReader(fh))
    assert float(rows[-1]["vx_mps"]) <= 5 / 3.6
    assert "slip_FL" in rows[0] and "brake_torque_RR_nm" in rows[0]
    assert fig.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_simulate_options_take_effect() -> None:
    p = abs_hil(
        "simulate",
        "--scenario",
        "low_mu",
        "--controller",
        "smc",
        "--gains",
        "16,15",
        "--actuator",
        "lag",
        "--control-period",
        "0.002",
        "--format",
        "json",
    )
    assert p.returncode == 0, p.stderr
    s = json.loads(p.stdout)
    assert (s["gains"], s["actuator"], s["control_period_s"]) == ([16.0, 15.0], "lag", 0.002)


def test_text_summary() -> None:
    p = abs_hil("simulate", "--controller", "none")
    assert p.returncode == 0
    assert "braking distance" in p.stdout and "wheel lock        YES" in p.stdout


@pytest.mark.parametrize(
    "args",
    [
        ("simulate", "--controller", "pid"),
        ("simulate", "--gains", "54"),
        ("simulate", "--gains", "a,b"),
        ("simulate", "--control-period", "-1"),
        ("simulate", "--no-such-flag"),
        ("simulate", "--scenario", "nowhere"),
        ("frobnicate",),
    ],
)
def test_bad_flags_give_one_line_and_exit_2(args: tuple[str, ...]) -> None:
    p = abs_hil(*args)
    assert p.returncode == 2
    assert p.stdout == ""
    assert len(p.stderr.strip().splitlines()) == 1
    assert "Traceback" not in p.stderr


def test_malformed_scenario_file(tmp_path: Path) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text(
        "name: x\ninitial_speed_kmh: 50\nexit_speed_kmh: 60\nroad: {mu: 1}\n"
        "driver: {brake_torque_front_nm: 1, brake_torque_rear_nm: 1}\n"
    )
    p = abs_hil("simulate", "--scenario", str(bad))
    assert p.returncode == 2
    assert p.stderr.strip().count("\n") == 0
    assert str(bad) in p.stderr and "exit_speed_kmh" in p.stderr


@pytest.mark.slow
def test_report_writes_table_and_figures(tmp_path: Path) -> None:
    p = abs_hil("report", "--out", str(tmp_path))
    assert p.returncode == 0, p.stderr
    md = (tmp_path / "report.md").read_text()
    assert "SMC+NDOB (paper)" in md and "70.53" in md and "BD_min" in md
    runs = json.loads((tmp_path / "report.json").read_text())
    assert {(r["scenario"], r["variant"]) for r in runs} >= {("high_mu", "smc"), ("low_mu", "smc-low")}
    for name in ("high_mu", "low_mu"):
        for fig in ("slip", "torque", "force_slip", "kpi"):
            assert (tmp_path / f"fig_{name}_{fig}.png").stat().st_size > 10_000
    found = json.loads((tmp_path / "conclusions.json").read_text())  # the paper's conclusions, checked
    assert set(found["verdicts"]) == {"BD", "ISE", "IACA"} and (tmp_path / "fig_conclusions.png").is_file()
    ecu = [c for c in found["cells"] if c["condition"] != "paper"]
    for name, key in (("BD", "bd_m"), ("ISE", "ise"), ("IACA", "iaca_nm")):  # each verdict from its ratios
        worse = sum(c[f"ratio_{key}"] > 1.0 for c in ecu)
        expected = "holds" if worse == 0 else "fails" if worse > len(ecu) / 2 else "weakened"
        assert found["verdicts"][name]["verdict"] == expected
    assert "conclusions survive" in (tmp_path / "index.html").read_text()


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (("run", "--interface", "nosuch"), "invalid choice: 'nosuch'"),
        (("controller", "--interface", "nosuch"), "invalid choice: 'nosuch'"),
        (("plant", "--iface", "vcan0", "--interface", "virtual"), "either --iface"),
        (("run", "--dbc", "/nonexistent.dbc"), "no such DBC file"),
        (("run", "--rate", "500", "--control-period", "0.001"), "--control-period must equal 1/--rate"),
        (("controller", "--output", "pwm"), "invalid choice"),
        (("simulate", "--actuator", "hydraulic", "--output", "torque"), "driven by valve modes"),
        (("plant", "--stops", "2", "--out", "run.csv"), "use it with --stops 1"),
        (("plant", "--stops", "0"), "--stops"),
    ],
)
def test_bad_bus_input_is_one_line(args: tuple[str, ...], needle: str) -> None:
    p = abs_hil(*args)
    assert p.returncode == 2, p.stderr
    assert needle in p.stderr and len(p.stderr.strip().splitlines()) == 1, p.stderr


def test_socketcan_without_kernel_support_says_so() -> None:
    import socket

    try:
        socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW).close()
        pytest.skip("this kernel has SocketCAN; the vcan-vm tests cover the real path")
    except OSError:
        pass
    p = abs_hil("controller", "--iface", "vcan0")
    assert p.returncode == 2
    assert "no SocketCAN" in p.stderr and len(p.stderr.strip().splitlines()) == 1


def test_run_on_the_embedded_default_bus() -> None:
    p = abs_hil("run", "--scenario", "low_mu", "--format", "json")
    assert p.returncode == 0, p.stderr
    s = json.loads(p.stdout)
    assert readme_json_keys() <= set(s)  # the README's shared keys, and each node's summary
    assert s["sensor_monitoring"] == s["controller_node"]["sensor_monitoring"] is not None
    assert s["nodes_ok"] and s["plant"]["mode"] == "lockstep" and s["controller_node"]["cycles"] > 0


def test_the_readme_quick_start_prints_what_the_readme_shows() -> None:
    """The README's first command, run as it says: every line of its output that repeats
    exactly (all but the estimates' errors and the wall time) is the README's."""
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    command = re.search(r"\.venv/bin/(abs-hil run [^\n]*)", text).group(1).split()
    shown = text[text.index("The first prints:") :].split("```")[1].strip().splitlines()
    p = abs_hil(*command[1:])
    assert p.returncode == 0, p.stderr
    printed = p.stdout.splitlines()
    repeatable = [line for line in shown if not line.lstrip().startswith(("inputs", "simulated", "..."))]
    assert len(repeatable) >= 7 and all(line in printed for line in repeatable), (repeatable, printed)


def test_busload_command() -> None:
    p = abs_hil("busload", "--format", "json")
    assert p.returncode == 0
    report = json.loads(p.stdout)
    assert report["total_worst_pct"] < 100.0 and report["without_truth_worst_pct"] <= 70.0


def test_a_ctrl_c_after_the_command_finished_does_not_kill_it() -> None:
    """A stop forwarded just as a node finished (``abs-hil run`` passing on a Ctrl-C) came
    after its summary was printed: the process still exits with the command's own code."""
    script = (
        "import os, signal, sys, time\n"
        "import abs_hil.cli as cli\n"
        "cli.main = lambda: print('summary') or 0\n"
        "real_exit = sys.exit\n"
        "def late_stop(code):\n"
        "    os.kill(os.getpid(), signal.SIGINT)\n"
        "    time.sleep(0.2)\n"
        "    real_exit(code)\n"
        "sys.exit = late_stop\n"
        "cli.entry()\n"
    )
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, cwd=ROOT, timeout=60)
    assert (done.returncode, done.stdout, done.stderr) == (0, "summary\n", "")
