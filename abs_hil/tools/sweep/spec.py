"""A sweep spec: base scenarios, one controller set-up, and parameters as grids and
distributions; every run's parameters follow from the seed and the run's index alone.

Runs are numbered scenario by scenario (in the spec's order), within a scenario grid point
by grid point (the grids crossed in the spec's order, the last varying fastest), and within a
grid point sample by sample. A distribution's value for run ``i`` is drawn from a generator
seeded with (seed, i, the parameter's name), so adding a parameter does not move the others.
"""

from __future__ import annotations

import json
import math
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from abs_hil.controllers import TORQUE_ON_HYDRAULIC, controller_class, normalise, torque_on_hydraulic
from abs_hil.controllers.base import controller_params
from abs_hil.core.actuators import ACTUATORS
from abs_hil.tools.sweep.specs import FOLDER, shipped_specs
from plant_emulator.scenario import ScenarioError, load_scenario, yaml_problem

#: Parameters of the controller's set-up rather than of the scenario's YAML.
CONFIG_PARAMETERS = ("tire_model_error", "gains", "controller", "actuator")
#: A parameter of the controller's own (its Params): ``param.NAME``.
PARAM_PREFIX = "param."
DISTRIBUTIONS = ("uniform", "normal", "choice", "grid")
#: The KPIs a run reports (a summary's keys), and those a criterion may judge.
KPI_COLUMNS = (
    "bd_m",
    "bd_min_m",
    "bd_ratio",
    "ise",
    "iaca_nm",
    "stop_time_s",
    "sim_s",
    "max_lock_s",
    "heading_deviation_deg",
    "max_yaw_rate_dps",
    "valve_switches_per_s",
    "speed_error_p99",
    "load_error_p99",
    "lock_above_15kmh_s",  # the longest lock above 15 km/h [s] (the envelope's)
    "bd_over_locked",  # BD over the locked-wheel stop's (controller none) on the same drawn road
)
FLAG_COLUMNS = ("wheel_lock", "reached_exit", "below_bound")
_TOP_KEYS = (
    "name",
    "seed",
    "controller",
    "actuator",
    "output",
    "select_low",
    "truth_inputs",
    "algo_params",
    "samples",
    "scenarios",
    "parameters",
    "criteria",
    "tune",
)


def excess(op: str, limit: float, value: float) -> float:
    """How far a value is past a criterion's limit ({max: limit} or {min: limit}); <= 0 passes."""
    return value - limit if op == "max" else limit - value


def criterion_label(kpi: str, op: str, limit: float) -> str:
    """``bd_ratio <= 1.1``."""
    return f"{kpi} {'<=' if op == 'max' else '>='} {limit:g}"


class SpecError(ValueError):
    """A spec that cannot be run; the message is one line naming the file and the key."""


@dataclass(frozen=True)
class Parameter:
    """One varied (or fixed) value: a dotted scenario key or a controller parameter."""

    key: str
    kind: str  # a DISTRIBUTIONS entry, or "fixed"
    values: tuple[Any, ...]  # uniform: (low, high); normal: (mean, std); choice, grid, fixed: the values
    clip: tuple[float, float] | None = None  # normal: drawn values are clipped to this

    @property
    def numeric(self) -> bool:
        """Its values are numbers (a float column), rather than lists (a JSON text column)."""
        return self.kind in ("uniform", "normal") or all(is_number(v) for v in self.values)

    def draw(self, seed: int, index: int) -> Any:
        """This parameter's value for a run (grid and fixed parameters are set by the run's place)."""
        rng = np.random.default_rng((seed, index, zlib.crc32(self.key.encode())))
        if self.kind == "uniform":
            return float(rng.uniform(*self.values))
        if self.kind == "normal":
            value = float(rng.normal(*self.values))
            return value if self.clip is None else min(max(value, self.clip[0]), self.clip[1])
        return self.values[int(rng.integers(len(self.values)))]


@dataclass(frozen=True)
class Run:
    """One run of a sweep: its scenario and every parameter's value."""

    index: int
    scenario: str
    values: dict[str, Any]

    @property
    def overrides(self) -> dict[str, Any]:
        return {k: v for k, v in self.values.items() if not is_config(k)}

    @property
    def algo_values(self) -> tuple[tuple[str, float], ...]:
        """The controller's own parameters this run sets (``param.NAME``), as a config holds them."""
        return tuple(
            (k.removeprefix(PARAM_PREFIX), float(v)) for k, v in self.values.items() if k.startswith(PARAM_PREFIX)
        )


def is_config(key: str) -> bool:
    """Whether a parameter sets the run's configuration (the controller's) rather than the scenario."""
    return key in CONFIG_PARAMETERS or key.startswith(PARAM_PREFIX)


@dataclass(frozen=True)
class SweepSpec:
    """A parsed sweep spec (plain data: it travels to the workers as it is)."""

    name: str
    seed: int
    controller: str
    actuator: str
    output: str | None
    select_low: bool
    truth_inputs: bool
    algo_params: str | None
    samples: int
    scenarios: tuple[tuple[str, tuple[Parameter, ...]], ...]
    criteria: tuple[tuple[str, str, float], ...]  # (kpi, "max" or "min", limit)
    source: str = ""
    raw: dict = field(default_factory=dict, compare=False)

    def judges_against_locked(self) -> bool:
        """Whether a run needs its locked-wheel stop: a criterion or the tuning objective is ``bd_over_locked``."""
        tune = self.raw.get("tune")
        objective = tune.get("objective") if isinstance(tune, dict) else None
        objectives = objective if isinstance(objective, list) else [objective]
        return "bd_over_locked" in objectives or any(kpi == "bd_over_locked" for kpi, _, _ in self.criteria)

    def parameters(self) -> list[Parameter]:
        """Every parameter of any scenario, once, by key (the result table's columns)."""
        seen: dict[str, Parameter] = {}
        for _, params in self.scenarios:
            for p in params:
                seen.setdefault(p.key, p)
        return list(seen.values())

    def _sizes(self) -> list[int]:
        grids = ([p for p in params if p.kind == "grid"] for _, params in self.scenarios)
        return [math.prod(len(p.values) for p in grid) * self.samples for grid in grids]

    @property
    def total_runs(self) -> int:
        return sum(self._sizes())

    def selected(self, limit: int | None = None) -> list[int]:
        """The runs to run: all of them, or ``limit`` spread evenly over the spec (runs are
        numbered scenario by scenario, so the first few would all be the first scenario's):
        a fair sample, the same on every call, so that a resumed partial sweep finds its own."""
        total = self.total_runs
        n = min(total, limit or total)
        return [k * total // n for k in range(n)]

    def run(self, index: int) -> Run:
        """The run at ``index`` (0 <= index < total_runs)."""
        if not 0 <= index < self.total_runs:
            raise IndexError(f"run {index} is not in this sweep (0-{self.total_runs - 1})")
        local, place = index, 0
        for place, size in enumerate(self._sizes()):  # noqa: B007 (the place is used after the loop)
            if local < size:
                break
            local -= size
        scenario, params = self.scenarios[place]
        point, rest = {}, local // self.samples
        for p in reversed([p for p in params if p.kind == "grid"]):  # the last grid varies fastest
            rest, digit = divmod(rest, len(p.values))
            point[p.key] = p.values[digit]
        values = {}
        for p in params:
            if p.kind == "grid":
                values[p.key] = point[p.key]
            elif p.kind == "fixed":
                values[p.key] = p.values[0]
            else:
                values[p.key] = p.draw(self.seed, index)
        return Run(index, scenario, values)


def is_number(value: Any) -> bool:
    """A YAML number (an int or a float, not a bool)."""
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def _number(value: Any, where: str, fail: Any) -> float:
    if not is_number(value) or not math.isfinite(value):
        fail(where, f"expected a number, got {value!r}")
    return float(value)


def _parameter(key: Any, value: Any, where: str, fail: Any) -> Parameter:
    """One entry of ``parameters:``: a fixed value, or a mapping naming one distribution."""
    if not isinstance(key, str) or not key or any(not part for part in key.split(".")):
        fail(
            where,
            "a parameter is a dotted scenario key (vehicle.mass_kg), param.NAME (the controller's own) or one of: "
            + ", ".join(CONFIG_PARAMETERS),
        )
    if not isinstance(value, dict):
        return Parameter(key, "fixed", (value,))
    kinds = [k for k in value if k in DISTRIBUTIONS]
    unknown = [k for k in value if k not in (*DISTRIBUTIONS, "clip")]
    if unknown or len(kinds) != 1:
        fail(where, f"expected one of {', '.join(DISTRIBUTIONS)} (normal may add clip: [low, high])")
    kind = kinds[0]
    args = value[kind]
    if not isinstance(args, list) or not args:
        fail(f"{where}.{kind}", "expected a non-empty list")
    clip = None
    if kind in ("uniform", "normal"):
        if len(args) != 2:
            fail(f"{where}.{kind}", "expected [low, high]" if kind == "uniform" else "expected [mean, std]")
        a, b = (_number(v, f"{where}.{kind}", fail) for v in args)
        if kind == "uniform" and not a < b:
            fail(f"{where}.uniform", "expected [low, high] with low < high")
        if kind == "normal" and not b > 0.0:
            fail(f"{where}.normal", "the standard deviation must be positive")
        args = [a, b]
    if "clip" in value:
        if kind != "normal":
            fail(f"{where}.clip", "only a normal distribution is clipped")
        bounds = value["clip"]
        if not (isinstance(bounds, list) and len(bounds) == 2):
            fail(f"{where}.clip", "expected [low, high]")
        clip = tuple(_number(v, f"{where}.clip", fail) for v in bounds)
        if not clip[0] < clip[1]:
            fail(f"{where}.clip", "expected [low, high] with low < high")
    return Parameter(key, kind, tuple(args), clip)


def _params(section: Any, where: str, fail: Any) -> list[Parameter]:
    if section is None:
        return []
    if not isinstance(section, dict):
        fail(where, "expected a mapping of parameter: distribution")
    return [_parameter(k, v, f"{where}.{k}", fail) for k, v in section.items()]


def _candidates(p: Parameter) -> tuple[Any, ...]:
    """Values that stand for a parameter when it is checked before any run (the ends of a range)."""
    if p.kind == "uniform":
        return p.values
    if p.kind == "normal":
        return (p.values[0], *(p.clip or ()))
    return p.values


def _check_controller(value: object, where: str, fail: Any, base: Path | None = None) -> str:
    """A spec's controller as it travels (a file's path absolute, relative to the spec's
    directory), or ``fail`` with why it does not load."""
    if not isinstance(value, str):
        fail(where, f"expected a controller's name, module:Class or file.py:Class, got {value!r}")
    spec = normalise(value, base)
    try:
        controller_class(spec)
    except ValueError as exc:
        fail(where, str(exc))
    return spec


def _check_algo_value(p: Parameter, controller: str, algo_params: str | None, where: str, fail: Any) -> None:
    """A ``param.NAME`` parameter: one the controller declares, each candidate a number."""
    for value in _candidates(p):
        if not is_number(value):
            fail(where, f"expected a number, got {value!r}")
        try:
            controller_params(controller_class(controller), algo_params, ((p.key.removeprefix(PARAM_PREFIX), value),))
        except ValueError as exc:
            fail(where, str(exc).split(": ", 1)[-1])


def _check_config_value(p: Parameter, where: str, fail: Any) -> None:
    for value in _candidates(p):
        if p.key == "tire_model_error" and not (is_number(value) and value > -1.0):
            fail(where, f"a tyre model error is a fraction above -1, got {value!r}")
        if p.key == "controller":
            _check_controller(value, where, fail)
        if p.key == "actuator" and value not in ACTUATORS:
            fail(where, f"expected actuators among: {', '.join(ACTUATORS)}, got {value!r}")
        if p.key == "gains" and not (
            isinstance(value, list) and len(value) == 2 and all(is_number(g) and g > 0 for g in value)
        ):
            fail(where, f"gains are a pair [K_front, K_rear] of positive numbers, got {value!r}")
    if p.key == "tire_model_error" and p.kind == "normal" and (p.clip is None or p.clip[0] <= -1.0):
        fail(where, "a normal tyre model error needs clip: [low, high] with low above -1")


def _check_scenario(name: str, params: list[Parameter], where: str, fail: Any) -> None:
    """Load the scenario with each parameter at each of its candidate values: an unknown key or
    a value out of the schema's range fails here, before any run, naming the key."""
    try:
        load_scenario(name)
    except ScenarioError as exc:
        fail(where, str(exc))
    for p in params:
        if is_config(p.key):
            continue
        for value in _candidates(p):
            try:
                load_scenario(name, {p.key: value})
            except ScenarioError as exc:
                fail(f"{where}: {p.key}", str(exc).split(": ", 1)[-1])


def _resolve_scenario(name: Any, base: Path, where: str, fail: Any) -> str:
    """A shipped name stays a name; a path is made absolute (relative to the spec's folder
    first, then to the working directory), so that a worker elsewhere reads the same file."""
    if not isinstance(name, str) or not name:
        fail(where, "expected a scenario name or YAML path")
    if not name.endswith((".yaml", ".yml")) and "/" not in name:  # a shipped name
        return name
    path = Path(name)
    for candidate in (base / path, path):
        if candidate.is_file():
            return str(candidate.resolve())
    return name  # loading it says what is missing


def parse_spec(data: Any, source: str = "<spec>") -> SweepSpec:
    """A spec from its YAML data; SpecError (one line: the source, the key, why) if it cannot run."""

    def fail(key: str, why: str) -> None:
        raise SpecError(f"{source}: {key}: {why}" if key else f"{source}: {why}")

    if not isinstance(data, dict):
        fail("", "expected a mapping (name, seed, scenarios, parameters, ...)")
    for key in data:
        if key not in _TOP_KEYS:
            fail(str(key), f"unknown key (expected one of: {', '.join(_TOP_KEYS)})")
    for key in ("seed", "scenarios"):
        if key not in data:
            fail(key, "missing required key")
    seed, samples = data["seed"], data.get("samples", 1)
    for key, value in (("seed", seed), ("samples", samples)):
        if isinstance(value, bool) or not isinstance(value, int) or value < (0 if key == "seed" else 1):
            fail(key, "expected a whole number" + (" >= 0" if key == "seed" else " >= 1"))
    base = Path(source).parent if source != "<spec>" else Path.cwd()
    controller, actuator = data.get("controller", "smc-ndob"), data.get("actuator", "ideal")
    controller = _check_controller(controller, "controller", fail, base)
    if actuator not in ACTUATORS:
        fail("actuator", f"expected one of: {', '.join(ACTUATORS)}")
    output = data.get("output")
    if output not in (None, "torque", "valve"):
        fail("output", "expected torque or valve")
    if torque_on_hydraulic(actuator, output, controller):
        fail("output", f"{TORQUE_ON_HYDRAULIC}: use valve (its default)")
    flags = {}
    for key in ("select_low", "truth_inputs"):
        flags[key] = data.get(key, False)
        if not isinstance(flags[key], bool):
            fail(key, "expected true or false")
    algo_params = data.get("algo_params")
    if algo_params is not None:
        if not isinstance(algo_params, str) or not (base / algo_params).is_file():
            fail("algo_params", f"no such file: {algo_params!r}")
        algo_params = str((base / algo_params).resolve())
        try:
            controller_params(controller_class(controller), algo_params)
        except ValueError as exc:
            fail("algo_params", str(exc))
    common = _params(data.get("parameters"), "parameters", fail)
    raw_scenarios = data["scenarios"]
    if isinstance(raw_scenarios, list):
        raw_scenarios = dict.fromkeys(raw_scenarios)
    if not isinstance(raw_scenarios, dict) or not raw_scenarios:
        fail("scenarios", "expected a list of scenario names, or a mapping of name: parameters")
    scenarios = []
    for name, section in raw_scenarios.items():
        where = f"scenarios.{name}"
        own = _params(section, where, fail)
        merged = {p.key: p for p in common} | {p.key: p for p in own}  # a scenario's own win
        params = list(merged.values())
        for p in params:
            if p.kind == "grid" and len(set(map(json.dumps, p.values))) != len(p.values):
                fail(f"{where}: {p.key}", "a grid lists each value once")
            if p.key in CONFIG_PARAMETERS:
                _check_config_value(p, f"{where}: {p.key}", fail)
            elif p.key.startswith(PARAM_PREFIX):
                _check_algo_value(p, controller, algo_params, f"{where}: {p.key}", fail)
        resolved = _resolve_scenario(name, base, where, fail)
        _check_scenario(resolved, params, where, fail)
        scenarios.append((resolved, tuple(params)))
    criteria = []
    raw_criteria = data.get("criteria") or {}
    if not isinstance(raw_criteria, dict):
        fail("criteria", "expected a mapping of KPI: {max: limit} or {min: limit}")
    for kpi, bound in raw_criteria.items():
        where = f"criteria.{kpi}"
        if kpi not in KPI_COLUMNS:
            fail(where, f"unknown KPI (expected one of: {', '.join(KPI_COLUMNS)})")
        if not (isinstance(bound, dict) and len(bound) == 1 and next(iter(bound)) in ("max", "min")):
            fail(where, "expected {max: limit} or {min: limit}")
        ((op, limit),) = bound.items()
        criteria.append((kpi, op, _number(limit, f"{where}.{op}", fail)))
    name = data.get("name", Path(source).stem)
    if not isinstance(name, str):
        fail("name", "expected a string")
    return SweepSpec(
        name=name,
        seed=seed,
        controller=controller,
        actuator=actuator,
        output=output,
        select_low=flags["select_low"],
        truth_inputs=flags["truth_inputs"],
        algo_params=algo_params,
        samples=samples,
        scenarios=tuple(scenarios),
        criteria=tuple(criteria),
        source=source,
        raw=data,
    )


def spec_path(name_or_path: str) -> str:
    """A spec file: the path as given, or a shipped spec's by its name (``envelope``)."""
    shipped = FOLDER / f"{name_or_path}.yaml"
    if "/" not in name_or_path and not Path(name_or_path).exists() and shipped.is_file():
        return str(shipped)
    return name_or_path


def load_spec(path: str) -> SweepSpec:
    """Read and parse a spec file (or a shipped spec by name); SpecError with one line if it
    cannot be used."""
    path = spec_path(path)
    if not Path(path).exists() and "/" not in path and not path.endswith(".yaml"):
        raise SpecError(f"{path}: no such spec file, nor a shipped spec (shipped: {', '.join(shipped_specs())})")
    try:
        text = Path(path).read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise SpecError(f"{path}: cannot read: {getattr(exc, 'strerror', None) or exc}") from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise SpecError(f"{path}: {yaml_problem(exc)}") from None
    return parse_spec(data, path)
