"""What a user types: every subcommand with bad paths, damaged and foreign files of every
supported suffix, and out-of-range values gets one line and a non-zero exit, never a
traceback, and leaves the working directory as it was. The table below must name every
subcommand, so a new one is covered when added."""

from __future__ import annotations

import argparse
import gzip
import random
from pathlib import Path

import can
import pytest

from abs_hil.cli import SUBCOMMANDS, build_parser, main

#: The log suffixes python-can reads and writes for us.
LOG_SUFFIXES = (".blf", ".asc", ".log", ".csv", ".asc.gz", ".log.gz", ".csv.gz")
#: Where a log goes in each command that reads one.
LOG_READERS = {
    "decode": ("decode", "{log}", "-o", "{tmp}/d.csv"),
    "kpi": ("kpi", "{log}"),
    "replay": ("replay", "{log}", "--interface", "virtual", "--channel", "user-paths"),
    "plot": ("plot", "{log}", "-o", "{tmp}/f.png"),
}

#: Bad input per subcommand: (arguments, expected exit code). ``{file}`` is an existing plain
#: file, ``{tmp}`` a writable folder, ``{yaml}`` a malformed YAML, ``{dbc}`` a DBC that is not
#: the contract.
BAD_INPUT: dict[str, list[tuple[tuple[str, ...], int]]] = {
    "run": [
        (("run", "--scenario", "no_such_scenario"), 2),
        (("run", "--scenario", "{yaml}"), 2),
        (("run", "--gains", "-1,-1"), 2),
        (("run", "--gains", "0,0"), 2),
        (("run", "--rate", "0"), 2),
        (("run", "--watchdog-cycles", "0"), 2),
        (("run", "--log", "{tmp}/missing/x.blf"), 2),
        (("run", "--log", "{file}/x.blf"), 2),
        (("run", "--interface", "no_such_interface"), 2),
        (("run", "--dbc", "{dbc}"), 2),
        (("run", "--format", "xml"), 2),
    ],
    "simulate": [
        (("simulate", "--out", "{file}/x.csv"), 2),
        (("simulate", "--out", "{tmp}"), 2),
        (("simulate", "--plot", "{tmp}/x.txt"), 2),
        (("simulate", "--plant-step", "-1"), 2),
        (("simulate", "--control-period", "0"), 2),
        (("simulate", "--tire-model-error", "-1"), 2),
        (("simulate", "--controller", "rule-based", "--algo-params", "{yaml}"), 2),
        (("simulate", "--actuator", "hydraulic", "--output", "torque"), 2),
        (("simulate", "--set", "road"), 2),
        (("simulate", "--set", "vehicle.mas_kg=1"), 2),
        (("simulate", "--set", "road.mu=[1"), 2),
        (("simulate", "--gains", "{yaml}"), 2),
        (("simulate", "--gains", "{tmp}/none.yaml"), 2),
    ],
    "sweep": [
        (("sweep", "{yaml}"), 2),
        (("sweep", "{tmp}/none.yaml"), 2),
        (("sweep", "{file}"), 2),
        (("sweep", "{file}", "--workers", "-1"), 2),
        (("sweep", "{file}", "--runs", "0"), 2),
        (("sweep", "{file}", "--out", "{file}"), 2),
    ],
    "envelope": [
        (("envelope", "--scenario", "no_such_road"), 2),
        (("envelope", "--controller", "none"), 2),
        (("envelope", "--workers", "-1"), 2),
        (("envelope", "--inputs", "sometimes"), 2),
        (("envelope", "--out", "{file}/x"), 2),
    ],
    "sweep_report": [
        (("sweep-report", "{tmp}/none"), 2),
        (("sweep-report", "{tmp}"), 2),
        (("sweep-report", "{tmp}", "--worst", "0"), 2),
    ],
    "tune": [
        (("tune", "{yaml}", "--algo", "smc"), 2),
        (("tune", "{file}"), 2),
        (("tune", "{file}", "--algo", "pid"), 2),
        (("tune", "{file}", "--algo", "smc", "--trials", "0"), 2),
        (("tune", "{file}", "--algo", "smc", "--out", "{file}"), 2),
        (("tune", "{spec}", "--algo", "rule-based"), 2),
    ],
    "compliance": [
        (("compliance", "--procedure", "no_such"), 2),
        (("compliance", "--vehicle-data", "{yaml}"), 2),
        (("compliance", "--vehicle-data", "{file}"), 2),
        (("compliance", "--vehicle-data", "{tmp}/none.yaml"), 2),
        (("compliance", "--out", "{file}"), 2),
        (("compliance", "--vehicle", "heavy"), 2),
        (("compliance", "--workers", "-1"), 2),
        (("compliance", "--interface", "no_such_interface", "--procedure", "lock"), 2),
        (("compliance", "--dbc", "{dbc}", "--interface", "virtual"), 2),
        (("compliance", "--algo-params", "{yaml}", "--algo", "rule-based", "--workers", "0"), 2),
        (("compliance", "--algo", "bogus"), 2),
        (("compliance", "--actuator", "hydraulic", "--output", "torque", "--workers", "0"), 2),
    ],
    "report": [
        (("report", "--out", "{file}"), 2),
        (("report", "--out", "/proc/no/such"), 2),
        (("report", "--format", "xml"), 2),
        (("report", "--only", "tables"), 2),
    ],
    "plant": [
        (("plant",), 2),
        (("plant", "--interface", "virtual", "--rate", "0"), 2),
        (("plant", "--interface", "virtual", "--stops", "0"), 2),
        (("plant", "--interface", "virtual", "--command-timeout", "-1"), 2),
        (("plant", "--interface", "virtual", "--out", "{tmp}/missing/x.csv"), 2),
        (("plant", "--interface", "virtual", "--dbc", "{dbc}"), 2),
    ],
    "controller": [
        (("controller",), 2),
        (("controller", "--interface", "virtual", "--hold-cycles", "9"), 2),
        (("controller", "--interface", "virtual", "--watchdog-cycles", "0"), 2),
        (("controller", "--interface", "virtual", "--dbc", "{dbc}"), 2),
        (("controller", "--interface", "virtual", "--gains", "-1,-1"), 2),
    ],
    "log": [
        (("log", "--interface", "virtual", "-o", "{tmp}/missing/x.blf"), 2),
        (("log", "--interface", "virtual", "-o", "{tmp}/x.unknown"), 2),
        (("log", "--interface", "virtual", "-o", "{tmp}/x.blf", "--duration", "-1"), 2),
    ],
    "decode": [
        (("decode", "{tmp}/none.blf"), 2),
        (("decode", "{file}", "-o", "{file}/x.csv"), 2),
        (("decode", "{file}", "--format", "json"), 2),
    ],
    "replay": [
        (("replay", "{tmp}/none.blf", "--interface", "virtual"), 2),
        (("replay", "{file}", "--interface", "virtual", "--speed", "0"), 2),
        (("replay", "{file}", "--interface", "virtual", "--loop", "0"), 2),
        (("replay", "{file}", "--interface", "virtual", "--start", "2", "--end", "1"), 2),
    ],
    "kpi": [
        (("kpi", "{tmp}/none.blf"), 2),
        (("kpi", "{file}", "--rate", "0"), 2),
        (("kpi", "{file}", "--scenario", "x"), 2),
    ],
    "plot": [(("plot", "{file}", "-o", "{tmp}/x.txt"), 2), (("plot", "{file}", "-o", "{file}/x.png"), 2)],
    "monitor": [(("monitor",), 2), (("monitor", "--interface", "virtual", "--refresh", "0"), 2)],
    "inject": [(("inject",), 2), (("inject", "--on-interface", "virtual", "--send", "nonsense"), 2)],
    "faults": [
        (("faults", "--a-interface", "virtual", "--only", "no_such_case"), 2),
        (("faults", "--rate", "0"), 2),
        (("faults", "--out", "{file}"), 2),
        (("faults", "--a-interface", "virtual", "--controller", "bogus"), 2),
        (("faults", "--a-interface", "virtual", "--algo", "smc", "--scenario", "no_such_road"), 2),
    ],
    "bench": [(("bench", "--format", "xml"), 2)],
    "controllers": [(("controllers", "--format", "xml"), 2)],
    "benchmark": [
        (("benchmark", "--algo", "nosuchmod:X"), 2),
        (("benchmark", "--workers", "-1"), 2),
        (("benchmark", "--out", "{file}"), 2),
    ],
    "busload": [(("busload", "--rate", "0"), 2), (("busload", "--dbc", "{dbc}"), 2)],
    "echo": [
        (("echo", "sideways", "--interface", "virtual"), 2),
        (("echo", "plant", "--interface", "virtual", "--rate", "0"), 2),
        (("echo", "plant", "--interface", "virtual", "--seconds", "-1"), 2),
        (("echo", "plant", "--interface", "no_such_interface"), 2),
        (("echo", "both", "--interface", "virtual", "--dbc", "{dbc}"), 2),
    ],
    "netns": [(("netns", "--", "{tmp}/no_such_command"), 127)],
    "diag": [
        (("controller", "--interface", "virtual", "--dtc-file", "{tmp}/no/such/dir/dtc.json"), 2),
        (("diag", "--interface", "virtual", "--channel", "diag-bad", "--timeout", "0.2", "read-dtc"), 1),  # no server
        (("diag", "--interface", "virtual", "read-did", "XYZ"), 2),
        (("diag", "--interface", "virtual", "read-did", "12345"), 2),
        (("diag", "--interface", "virtual", "snapshot", "Q0035-31"), 2),
        (("diag", "--interface", "virtual", "read-dtc", "--mask", "0x100"), 2),
        (("diag", "--interface", "virtual", "--diag-ids", "0x7E0,0x7E8", "read-dtc"), 2),
        (("diag", "--interface", "virtual", "--timeout", "0", "read-dtc"), 2),
        (("diag", "--interface", "virtual", "session", "safety"), 2),
        (("diag", "--interface", "virtual", "routine", "start", "--wheel", "XX"), 2),
        (("diag", "--interface", "virtual"), 2),
        (("diag", "--interface", "no_such_interface", "read-dtc"), 2),
    ],
}


def test_every_subcommand_has_bad_input_cases() -> None:
    names = {module.__name__.rsplit(".", 1)[-1] for module in SUBCOMMANDS}
    assert names == set(BAD_INPUT), "add the new subcommand's bad input to BAD_INPUT"


@pytest.fixture
def files(tmp_path: Path) -> dict[str, str]:
    plain = tmp_path / "plain.blf"
    plain.write_bytes(b"not a log at all\n")
    yaml = tmp_path / "bad.yaml"
    yaml.write_text("vehicle: [unclosed\n  mass_kg: 1500\n")
    dbc = tmp_path / "other.dbc"
    dbc.write_text('VERSION ""\n\nBU_: A\n\nBO_ 1 Other: 8 A\n SG_ X : 0|8@1+ (1,0) [0|255] "" A\n')
    spec = tmp_path / "spec.yaml"
    spec.write_text(
        "name: s\nseed: 1\nscenarios: [high_mu]\ntune: {objective: bd_ratio, gains: {front: [1, 9], rear: [1, 9]}}\n"
    )
    return {"file": str(plain), "tmp": str(tmp_path), "yaml": str(yaml), "dbc": str(dbc), "spec": str(spec)}


def one_line_failure(capfd: pytest.CaptureFixture, argv: list[str], expected_rc: int) -> str:
    """Run the command in this process; it must exit as expected with one line on stderr."""
    rc = main(argv)
    err = capfd.readouterr().err
    assert rc == expected_rc, (argv, rc, err)
    assert "Traceback" not in err, err
    assert len(err.strip().splitlines()) == 1, err
    return err


@pytest.mark.parametrize(
    ("argv", "expected_rc"),
    [case for cases in BAD_INPUT.values() for case in cases],
    ids=[" ".join(argv) for cases in BAD_INPUT.values() for argv, _ in cases],
)
def test_bad_input_is_one_line_and_an_exit_code_and_leaves_no_file(
    argv: tuple[str, ...],
    expected_rc: int,
    files: dict[str, str],
    capfd: pytest.CaptureFixture,
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """Run in an empty working directory: afterwards it and the test's folder hold what they
    held before (no output folder made for a command that was refused)."""
    root = Path(files["tmp"])
    (root / "cwd").mkdir()
    monkeypatch.chdir(root / "cwd")
    before = sorted(p.relative_to(root) for p in root.rglob("*"))
    one_line_failure(capfd, [a.format(**files) for a in argv], expected_rc)
    assert sorted(p.relative_to(root) for p in root.rglob("*")) == before


def _damaged(path: Path, kind: str) -> None:
    """A file that is not a log of its suffix: random bytes, or text of another kind."""
    body = random.Random(7).randbytes(3000) if kind == "bytes" else b"timestamp;this is no CAN log\n" * 50
    path.write_bytes(gzip.compress(body) if path.suffix == ".gz" and kind == "text" else body)


@pytest.mark.parametrize("suffix", LOG_SUFFIXES)
@pytest.mark.parametrize("kind", ["bytes", "text"])
@pytest.mark.parametrize("command", sorted(LOG_READERS))
def test_a_damaged_log_of_every_suffix_is_one_line(
    command: str, kind: str, suffix: str, tmp_path: Path, capfd: pytest.CaptureFixture
) -> None:
    log = tmp_path / f"damaged{suffix}"
    _damaged(log, kind)
    argv = [a.format(log=log, tmp=tmp_path) for a in LOG_READERS[command]]
    err = one_line_failure(capfd, argv, 2)
    assert str(log) in err


def foreign_log(path: Path, frames: int = 3000) -> None:
    """A well-formed log of another bus's traffic (IDs the contract does not know)."""
    writer = can.Logger(str(path))
    for k in range(frames):
        writer.on_message_received(
            can.Message(timestamp=1000.0 + k * 0.001, arbitration_id=0x700 + k % 8, data=[k % 256] * 8)
        )
    writer.stop()


@pytest.mark.parametrize("suffix", LOG_SUFFIXES)
def test_a_foreign_log_decodes_with_its_ids_counted_and_has_no_kpis(
    suffix: str, tmp_path: Path, capfd: pytest.CaptureFixture
) -> None:
    log = tmp_path / f"other{suffix}"
    foreign_log(log)
    assert main(["decode", str(log), "-o", str(tmp_path / "d.csv")]) == 0
    assert "other IDs skipped: 3000" in capfd.readouterr().err
    assert "no sensor cycles" in one_line_failure(capfd, ["kpi", str(log)], 2)


def test_a_truncated_blf_says_where_it_stopped_and_strict_fails(tmp_path: Path, capfd: pytest.CaptureFixture) -> None:
    whole, cut = tmp_path / "whole.blf", tmp_path / "cut.blf"
    foreign_log(whole, 20000)
    data = whole.read_bytes()
    cut.write_bytes(data[: len(data) // 2])
    assert main(["decode", str(cut), "-o", str(tmp_path / "d.csv")]) == 0
    err = capfd.readouterr().err
    assert "stopped after frame" in err and "truncated" in err
    assert main(["decode", str(cut), "-o", str(tmp_path / "d.csv"), "--strict"]) == 1
    assert main(["decode", str(whole), "-o", str(tmp_path / "d.csv"), "--strict"]) == 0


def test_every_option_has_help_text() -> None:
    sub = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    missing = [
        f"{name} {'/'.join(action.option_strings) or action.dest}"
        for name, parser in sub.choices.items()
        for action in parser._actions
        if not action.help and action.dest != "help"
    ]
    assert not missing


def test_an_output_file_never_gets_new_directories_and_an_output_folder_does_when_written(tmp_path: Path) -> None:
    from abs_hil.cli.common import writable_dir, writable_file

    with pytest.raises(argparse.ArgumentTypeError, match="create it first"):
        writable_file(str(tmp_path / "missing" / "x.csv"))
    assert not (tmp_path / "missing").exists()
    assert writable_file(str(tmp_path / "x.csv")) and not (tmp_path / "x.csv").exists()  # checked, not left behind
    assert writable_dir(str(tmp_path / "a" / "b")) and not (tmp_path / "a").exists()  # checked, not made yet
    argv = ["envelope", "--scenario", "low_mu", "--actuator", "ideal", "--inputs", "estimated", "--workers", "0"]
    assert main([*argv, "--controller", "smc-ndob", "--out", str(tmp_path / "a" / "b")]) == 0
    assert (tmp_path / "a" / "b" / "envelope.json").is_file()  # made by the command as it wrote
