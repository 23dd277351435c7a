"""Arguments and helpers shared by several subcommands."""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import tempfile
from pathlib import Path

import yaml

from abs_hil.analysis.measurement import MeasurementError, kind_of
from abs_hil.controllers import CONTROLLERS, controller_class, normalise
from abs_hil.controllers.base import controller_params
from abs_hil.core.actuators import ACTUATORS
from plant_emulator.scenario import Scenario, ScenarioError, load_scenario, parse_override


class CliError(Exception):
    """Bad input found while running a subcommand (a scenario, a file, a value)."""


def gains_pair(text: str) -> tuple[float, float]:
    """Parse ``--gains Kf,Kr``, or a YAML file holding ``gains: [Kf, Kr]`` (as abs-hil tune writes)."""
    if text.endswith((".yaml", ".yml")):
        return gains_file(text)
    try:
        kf, kr = (float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected two numbers K_front,K_rear or a YAML file, got {text!r}") from None
    if not (0.0 < kf < math.inf and 0.0 < kr < math.inf):
        raise argparse.ArgumentTypeError(f"gains must be positive numbers (1/s), got {text!r}")
    return kf, kr


def gains_file(path: str) -> tuple[float, float]:
    """The ``gains: [K_front, K_rear]`` of a YAML file."""
    try:
        data = yaml.safe_load(Path(path).read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError) as exc:
        raise argparse.ArgumentTypeError(f"{path}: cannot read: {getattr(exc, 'strerror', None) or exc}") from None
    except yaml.YAMLError:
        raise argparse.ArgumentTypeError(f"{path}: malformed YAML") from None
    pair = data.get("gains") if isinstance(data, dict) else None
    if not (isinstance(pair, list) and len(pair) == 2):
        raise argparse.ArgumentTypeError(f"{path}: gains: expected a pair [K_front, K_rear]")
    try:
        return gains_pair(",".join(str(v) for v in pair))
    except argparse.ArgumentTypeError as exc:
        raise argparse.ArgumentTypeError(f"{path}: gains: {exc}") from None


def positive_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not value > 0.0 or value == float("inf"):
        raise argparse.ArgumentTypeError(f"expected a positive number, got {text!r}")
    return value


def non_negative_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not value >= 0.0 or value == float("inf"):
        raise argparse.ArgumentTypeError(f"expected a number of at least 0, got {text!r}")
    return value


def model_error(text: str) -> float:
    """--tire-model-error: a relative error above -1 (the nominal tire keeps a positive force)."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not -1.0 < value < math.inf:
        raise argparse.ArgumentTypeError(f"expected a fraction above -1 (e.g. 0.15 or -0.7), got {text!r}")
    return value


def cycle_rate(text: str) -> float:
    """--rate of a plant's cycle [Hz]: 1 to 20000 (its period, in whole microseconds, goes in RunControl)."""
    value = positive_float(text)
    if not 1.0 <= value <= 20000.0:
        raise argparse.ArgumentTypeError(f"expected a cycle rate in 1-20000 Hz, got {text!r}")
    return value


def int_in(low: int, high: int, why: str = ""):
    """An argparse type: a whole number in [low, high]."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
        if not low <= value <= high:
            raise argparse.ArgumentTypeError(f"expected a whole number in {low}-{high}{why}, got {text!r}")
        return value

    return parse


def positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a whole number of at least 1, got {text!r}")
    return value


#: What matplotlib writes, by suffix (``plt.gcf().canvas.get_supported_filetypes()``).
FIGURE_SUFFIXES = (".eps", ".jpeg", ".jpg", ".pdf", ".pgf", ".png", ".ps", ".raw", ".rgba", ".svg", ".svgz", ".tif")
FIGURE_SUFFIXES += (".tiff", ".webp")


def writable_file(text: str) -> str:
    """An output file: in a directory that exists (a file you name is never given new
    directories), not a directory itself, and writable now, before any work is done.
    A file that was not there before the check is not left behind."""
    path = Path(text)
    parent = path.parent
    if path.is_dir():
        raise argparse.ArgumentTypeError(f"{text}: is a directory, not a file")
    if not parent.exists():
        raise argparse.ArgumentTypeError(f"{text}: no directory {str(parent)!r} (create it first)")
    if not parent.is_dir():
        raise argparse.ArgumentTypeError(f"{text}: {str(parent)!r} is not a directory")
    existed = path.exists()
    try:
        with open(path, "a"):
            pass
    except OSError as exc:
        raise argparse.ArgumentTypeError(f"{text}: cannot write: {exc.strerror or exc}") from None
    if not existed:
        path.unlink(missing_ok=True)
    return text


def measurement_file(text: str) -> str:
    """An output measurement file: a writable file whose suffix names a format it is written in."""
    try:
        kind_of(text)
    except MeasurementError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    return writable_file(text)


def figure_file(text: str) -> str:
    """An output figure: a writable file whose suffix matplotlib writes."""
    if Path(text).suffix.lower() not in FIGURE_SUFFIXES:
        raise argparse.ArgumentTypeError(f"{text}: a figure's suffix is one of {' '.join(FIGURE_SUFFIXES)}")
    return writable_file(text)


def writable_dir(text: str) -> str:
    """An output directory that can be written or created. It is left as it was found: what
    this check creates it removes again, and the command makes the directory when it writes,
    so that a command refused later leaves nothing behind."""
    path = Path(text)
    if path.exists() and not path.is_dir():
        raise argparse.ArgumentTypeError(f"{text}: is a file, not a directory")
    missing = [p for p in (path.absolute(), *path.absolute().parents) if not p.exists()]
    try:
        path.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=path):
            pass
    except OSError as exc:
        raise argparse.ArgumentTypeError(f"{text}: cannot write there: {exc.strerror or exc}") from None
    finally:
        for made in (p for p in missing if p.is_dir()):  # deepest first
            made.rmdir()
    return os.fspath(path)


def override(text: str) -> str:
    """--set KEY=VALUE: checked for its form here, judged against the scenario's schema on load."""
    try:
        parse_override(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    return text


def add_set_argument(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--set",
        dest="overrides",
        type=override,
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="set one scenario value over its YAML, a dotted key and a YAML value "
        "(e.g. --set vehicle.mass_kg=1250 --set road.mu=0.85); repeatable",
    )


def add_plant_arguments(parser: argparse.ArgumentParser) -> None:
    """--scenario, --set, --actuator, --plant-step: how the plant is set up."""
    parser.add_argument("--scenario", default="high_mu", help="shipped scenario name or YAML path (default high_mu)")
    add_set_argument(parser)
    parser.add_argument(
        "--actuator", choices=sorted(ACTUATORS), default="ideal", help="brake actuator model (default ideal)"
    )
    parser.add_argument(
        "--plant-step",
        type=positive_float,
        default=None,
        metavar="S",
        help="plant integration step in seconds (default 0.0005)",
    )


def controller_spec(text: str) -> str:
    """A controller argparse can take: a registered name, module:Class or file.py:Class that
    loads (a file's path made absolute, so that it names the same file everywhere)."""
    spec = normalise(text)
    try:
        controller_class(spec)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    return spec


CONTROLLER_HELP = (
    "control algorithm: a name (abs-hil controllers lists them), package.module:Class or path/to/file.py:Class"
)


def add_controllers_argument(parser: argparse.ArgumentParser, help_suffix: str) -> None:
    """--algo (or --controller), repeatable: the controllers a command compares (``controllers``)."""
    parser.add_argument(
        "--algo",
        "--controller",
        dest="controllers",
        type=controller_spec,
        action="append",
        metavar="ALGO",
        help=CONTROLLER_HELP + help_suffix,
    )


def add_controller_choice(parser: argparse.ArgumentParser) -> None:
    """--controller (or --algo): which control algorithm, the same on every command, and
    --algo-params: its own parameters."""
    parser.add_argument(
        "--controller",
        "--algo",
        dest="controller",
        type=controller_spec,
        default="smc-ndob",
        metavar="ALGO",
        help=CONTROLLER_HELP,
    )
    parser.add_argument(
        "--algo-params",
        "--rule-params",
        dest="algo_params",
        type=lambda text: str(Path(text).resolve()),  # as it travels to a node's process, a sweep's workers
        metavar="YAML",
        help="the controller's own parameters over its defaults (rule-based: as in its rule_based.yaml)",
    )
    parser.add_argument(
        "--param",
        dest="algo_values",
        type=param_value,
        action="append",
        metavar="NAME=VALUE",
        help="one of the controller's own parameters, over --algo-params (repeatable)",
    )


def check_controller_arguments(args: argparse.Namespace) -> None:
    """The controller's --algo-params, checked against what it declares (one line if not)."""
    path, values = getattr(args, "algo_params", None), algo_values(args)
    if path is None and not values:
        return
    try:
        controller_params(controller_class(args.controller), path, values)
    except ValueError as exc:
        raise CliError(f"--algo-params: {exc}" if path else str(exc)) from None


def algo_values(args: argparse.Namespace) -> tuple[tuple[str, float], ...]:
    """The ``--param`` values as a config holds them."""
    return tuple(getattr(args, "algo_values", None) or ())


def param_value(text: str) -> tuple[str, float]:
    """``NAME=VALUE``, a controller parameter's value (a finite number)."""
    name, sep, value = text.partition("=")
    try:
        number = float(value)
    except ValueError:
        number = math.nan
    if not sep or not name or not math.isfinite(number):
        raise argparse.ArgumentTypeError(f"expected NAME=NUMBER, got {text!r}")
    return name, number


def default_gains_text() -> str:
    """Each SMC law's default gains, as ``--help`` states them (from the laws themselves)."""
    return "; ".join(
        f"{name} {','.join(f'{g:g}' for g in law.default_gains)}"
        for name, law in sorted(CONTROLLERS.items())
        if law.uses_gains
    )


def add_controller_arguments(parser: argparse.ArgumentParser) -> None:
    """The controller choice (--controller, or --algo) and its tuning."""
    add_controller_choice(parser)
    parser.add_argument(
        "--gains",
        type=gains_pair,
        default=None,
        metavar="KF,KR",
        help="SMC gains K_front,K_rear in 1/s, or a YAML file with gains: [KF, KR] (abs-hil tune writes one); "
        f"default: one set for every road ({default_gains_text()})",
    )
    parser.add_argument(
        "--paper-gains",
        action="store_true",
        help="with no --gains, the scenario's own: the paper's per-road Table 3 values, which need the "
        "road's mu an ECU does not know (a bench comparison)",
    )
    parser.add_argument(
        "--control-period",
        type=positive_float,
        default=None,
        metavar="S",
        help="control period in seconds (default 0.001; on a bus the plant's cycle, which its RunControl states)",
    )
    parser.add_argument(
        "--output",
        choices=("torque", "valve"),
        default=None,
        help="what the controller commands: torque, or valve modes from its own pressure estimate "
        "(default: valve for the hydraulic actuator, torque otherwise)",
    )
    parser.add_argument(
        "--boundary-layer",
        type=non_negative_float,
        default=None,
        metavar="SLIP",
        help="SMC's boundary layer, sat(s/SLIP) for sign(s); 0: the paper's sign function (default: the sign "
        "function, 0.2 behind valves or the lag actuator, which cannot follow its switching)",
    )
    parser.add_argument(
        "--select-low", action="store_true", help="select-low on the rear axle: the low-mu side governs both"
    )
    parser.add_argument(
        "--tire-model-error",
        type=model_error,
        default=0.0,
        metavar="FRACTION",
        help="scale the controller's nominal tire model by 1+FRACTION (e.g. 0.15), a robustness study",
    )
    parser.add_argument(
        "--truth-inputs",
        action="store_true",
        help="bench only: hand the controller the plant's true speed, acceleration and wheel loads instead "
        "of its estimates (the paper's setting; named so in every summary and log)",
    )


def scenario_from(args: argparse.Namespace) -> Scenario:
    """The scenario named by --scenario, with its --set values."""
    try:
        return load_scenario(args.scenario, dict(parse_override(text) for text in getattr(args, "overrides", ())))
    except ScenarioError as exc:
        raise CliError(str(exc)) from None


def add_spec_argument(parser: argparse.ArgumentParser, what: str) -> None:
    """The positional SPEC: a YAML file, or a shipped spec by name (listed from the package)."""
    from abs_hil.tools.sweep.specs import shipped_specs

    names = ", ".join(shipped_specs())
    parser.add_argument(
        "spec", metavar="SPEC", help=f"{what}: a YAML file (docs/sweeps.md), or a shipped one by name ({names})"
    )


def progress_shown(args: argparse.Namespace) -> bool | None:
    """A long command's progress bar: on a terminal (None) for text, never (False) for JSON."""
    return None if getattr(args, "format", "text") == "text" else False


def add_format_argument(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--format",
        choices=("text", "json"),
        default="text",
        help="text for people (default) or json for programs",
    )


def print_json(obj: object) -> None:
    json.dump(obj, sys.stdout, indent=2)
    sys.stdout.write("\n")


def supervisor_text(supervisor: dict) -> str:
    """What the safety supervisor did: nothing, braking given back, or the brakes handed to the driver."""
    parts = []
    if supervisor["give_backs"]:
        parts.append(f"braking given back {supervisor['give_backs']}x ({supervisor['given_back_wheel_s']:.3f} wheel-s)")
    if supervisor["reason"]:
        parts.append(f"base braking from {supervisor['base_braking_at_s']:.3f} s: {supervisor['reason']}")
    return "; ".join(parts) or "no intervention"


def secoc_lines(secoc: dict | None) -> list[str]:
    """A node's SecOC line: frames authenticated, and those rejected by cause (none without --secoc)."""
    if secoc is None:
        return []
    rejected = ", ".join(f"{k} {v}" for k, v in secoc["rejections"].items() if v) or "none"
    return [f"  secoc             {secoc['authenticated']} frames authenticated; rejected: {rejected}"]
