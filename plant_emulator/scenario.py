"""Test scenarios: YAML files validated on load into plain, typed data.

A scenario is named by a file shipped in ``plant_emulator/scenarios`` (``high_mu``) or by
a path to a YAML file. Every error is a :class:`ScenarioError` whose one-line message
names the file and the offending key.
"""

from __future__ import annotations

import copy
import dataclasses
import functools
import json
import math
import zlib
from collections.abc import Mapping
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import yaml

from abs_hil.core.actuators import ActuatorParams
from plant_emulator.driver import STEERING, DriverParams
from plant_emulator.road import Profile, Road
from plant_emulator.sensors import (
    FAULT_KINDS,
    INERTIAL,
    WHEEL_NAMES,
    InertialSensorParams,
    SensorFault,
    SensorParams,
    WheelSpeedSensorParams,
)
from plant_emulator.vehicle import VehicleParams

KMH = 1.0 / 3.6


class ScenarioError(ValueError):
    """A scenario file that cannot be used; the message is one line naming file and key."""


@dataclass(frozen=True)
class Scenario:
    """One braking test: initial and exit speed, road, driver input, default gains."""

    name: str
    description: str
    initial_speed_mps: float
    exit_speed_mps: float
    road: Road
    driver_torque_nm: tuple[float, float, float, float]
    driver: DriverParams
    gains: dict[str, tuple[float, float]]
    max_time_s: float
    vehicle: VehicleParams = field(default_factory=VehicleParams)
    actuator: ActuatorParams = field(default_factory=ActuatorParams)
    sensors: SensorParams = field(default_factory=SensorParams)
    source: str = ""
    #: identifies the scenario's checked data (the plant states it in RunControl, so that a
    #: log's KPIs find their shipped scenario); 0: not known
    digest: int = 0

    @property
    def steer_rad(self) -> float:
        """The fixed road-wheel angle (the heading-holding driver starts from it)."""
        return math.radians(self.driver.steer_deg)


_SCHEMA: dict[str, Any] = {
    "name": str,
    "description": str,
    "initial_speed_kmh": float,
    "exit_speed_kmh": float,
    "road": {"mu": "profile", "mu_left": "profile", "mu_right": "profile", "grade": "grade"},
    "driver": {
        "brake_torque_front_nm": float,
        "brake_torque_rear_nm": float,
        "steering": str,
        **{f.name: float for f in dataclasses.fields(DriverParams) if f.name != "steering"},
    },
    "gains": {"smc": "pair", "smc-ndob": "pair"},
    "max_time_s": float,
    "vehicle": dict.fromkeys(VehicleParams._fields, float),
    "actuator": {f.name: float for f in dataclasses.fields(ActuatorParams)},
    "sensors": {
        "seed": "count",
        "wheel_speed": {
            "teeth": "count",
            "timer_resolution_s": float,
            "min_speed_kmh": float,
            "pitch_error": float,
            "noise_rad_s": float,
            "tyre_radius_error": "wheels",
        },
        "inertial": {
            "accel_noise_mps2": float,
            "accel_bias_mps2": "xy",
            "yaw_rate_noise_rad_s": float,
            "yaw_rate_bias_rad_s": float,
            "filter_lag_s": float,
        },
    },
    "faults": "faults",
}
#: The steepest grade a scenario may have (30 %: far beyond any road; a stop must stay possible).
MAX_GRADE = 0.3
#: A tyre's radius may differ from nominal by at most this (a space-saver spare is about 10 %).
MAX_RADIUS_ERROR = 0.15
#: Parameters that may be zero (a resistance or delay switched off); the rest must be positive.
_MAY_BE_ZERO = frozenset({"rolling_resistance", "drag_area_m2", "delay_s", "cg_height_m"})
_REQUIRED = ("name", "initial_speed_kmh", "exit_speed_kmh", "road", "driver")


def _check(value: Any, spec: Any, where: str, fail: Any) -> Any:
    """Validate one value against its schema entry; return it converted."""
    if isinstance(spec, dict):
        if not isinstance(value, dict):
            fail(where, "expected a mapping")
        out = {}
        for key, item in value.items():
            path = f"{where}.{key}" if where else str(key)
            if key not in spec:
                fail(path, f"unknown key (expected one of: {', '.join(spec)})")
            out[key] = _check(item, spec[key], path, fail)
        return out
    if spec is str:
        if not isinstance(value, str):
            fail(where, "expected a string")
        return value
    if spec == "profile":
        return _profile(value, where, fail)
    if spec == "grade":
        profile = _profile(value, where, fail, signed=True)
        for i, (_, grade) in enumerate(profile):
            if abs(grade) > MAX_GRADE:
                fail(f"{where}[{i}]" if len(profile) > 1 else where, f"a grade is rise over run, within +-{MAX_GRADE}")
        return profile
    if spec == "count":
        number = _check(value, float, where, fail)
        if number != int(number) or number < 0:
            fail(where, "expected a whole number >= 0")
        return int(number)
    if spec in ("wheels", "xy"):
        n = 4 if spec == "wheels" else 2
        if not (isinstance(value, list) and len(value) == n):
            fail(where, "expected [FL, FR, RL, RR]" if n == 4 else "expected [x, y]")
        return tuple(_check(v, float, f"{where}[{i}]", fail) for i, v in enumerate(value))
    if spec == "faults":
        return _faults(value, where, fail)
    if spec == "pair":
        if not (isinstance(value, list) and len(value) == 2):
            fail(where, "expected a pair [K_front, K_rear]")
        return tuple(_check(v, float, f"{where}[{i}]", fail) for i, v in enumerate(value))
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        fail(where, f"expected a number, got {type(value).__name__}")
    if not math.isfinite(value):
        fail(where, "must be a finite number")
    return float(value)


def _profile(value: Any, where: str, fail: Any, signed: bool = False) -> Profile:
    """A mu (or grade), or a piecewise-constant profile [[from_m, value], ...] starting at 0 m."""
    if not isinstance(value, list):
        mu = _check(value, float, where, fail)
        if mu < 0.0 and not signed:
            fail(where, "must not be negative")
        return ((0.0, mu),)
    if not value:
        fail(where, "expected a mu or a list of [from_m, mu] pairs")
    out: list[tuple[float, float]] = []
    for i, item in enumerate(value):
        if not (isinstance(item, list) and len(item) == 2):
            fail(f"{where}[{i}]", "expected a pair [from_m, mu]")
        x, mu = (_check(v, float, f"{where}[{i}]", fail) for v in item)
        if mu < 0.0 and not signed:
            fail(f"{where}[{i}]", "mu must not be negative")
        if (i == 0 and x != 0.0) or (i > 0 and x <= out[-1][0]):
            fail(f"{where}[{i}]", "distances must start at 0 and increase")
        out.append((x, mu))
    return tuple(out)


def _faults(value: Any, where: str, fail: Any) -> tuple[SensorFault, ...]:
    """``faults:``: a list of {t_s, sensor, kind[, size]}."""
    if not isinstance(value, list):
        fail(where, "expected a list of {t_s, sensor, kind} entries")
    sensors = (*WHEEL_NAMES, INERTIAL)
    out = []
    for i, item in enumerate(value):
        at = f"{where}[{i}]"
        entry = _check(item, {"t_s": float, "sensor": str, "kind": str, "size": float}, at, fail)
        for key in ("t_s", "sensor", "kind"):
            if key not in entry:
                fail(f"{at}.{key}", "missing required key")
        if entry["t_s"] < 0.0:
            fail(f"{at}.t_s", "must not be negative")
        if entry["sensor"] not in sensors:
            fail(f"{at}.sensor", f"expected one of: {', '.join(sensors)}")
        kinds = ("bias_step",) if entry["sensor"] == INERTIAL else tuple(k for k in FAULT_KINDS if k != "bias_step")
        if entry["kind"] not in kinds:
            fail(f"{at}.kind", f"for {entry['sensor']} expected one of: {', '.join(kinds)}")
        default = {"noisy": 10.0, "bias_step": 2.0}.get(entry["kind"], 0.0)
        size = entry.get("size", default)
        if entry["kind"] == "noisy" and size <= 0.0:
            fail(f"{at}.size", "a noisy sensor's noise [rad/s] must be positive")
        out.append(SensorFault(entry["t_s"], entry["sensor"], entry["kind"], size))
    return tuple(out)


def _sensors(data: dict[str, Any], faults: tuple[SensorFault, ...], fail: Any) -> SensorParams:
    """The ``sensors:`` section as parameters, checked."""
    wheel, inertial = dict(data.get("wheel_speed", {})), dict(data.get("inertial", {}))
    if wheel.get("teeth", 1) < 1:
        fail("sensors.wheel_speed.teeth", "must be at least 1")
    for key in ("timer_resolution_s", "min_speed_kmh"):
        if key in wheel and wheel[key] <= 0.0:
            fail(f"sensors.wheel_speed.{key}", "must be positive")
    for key in ("pitch_error", "noise_rad_s"):
        if key in wheel and not 0.0 <= wheel[key] < 0.5:
            fail(
                f"sensors.wheel_speed.{key}", "must be in [0, 0.5)" if key == "pitch_error" else "must not be negative"
            )
    for i, error in enumerate(wheel.get("tyre_radius_error", ())):
        if abs(error) > MAX_RADIUS_ERROR:
            fail(f"sensors.wheel_speed.tyre_radius_error[{i}]", f"must be within +-{MAX_RADIUS_ERROR}")
    for key in ("accel_noise_mps2", "yaw_rate_noise_rad_s", "filter_lag_s"):
        if key in inertial and inertial[key] < 0.0:
            fail(f"sensors.inertial.{key}", "must not be negative")
    return SensorParams(
        seed=data.get("seed", SensorParams.seed),
        wheel_speed=WheelSpeedSensorParams(**wheel),
        inertial=InertialSensorParams(**inertial),
        faults=faults,
    )


def _non_negative(data: dict[str, Any], keys: tuple[str, ...], fail: Any, prefix: str = "") -> None:
    for key in keys:
        if key in data and data[key] < 0.0:
            fail(prefix + key, "must not be negative")


def scenario_path(name_or_path: str) -> Path:
    """The YAML file of a shipped scenario name, or the given path."""
    if name_or_path.endswith((".yaml", ".yml")) or "/" in name_or_path:
        return Path(name_or_path)
    return Path(str(resources.files("plant_emulator") / "scenarios" / f"{name_or_path}.yaml"))


def shipped_scenarios() -> list[str]:
    """Names of the scenarios shipped with the package."""
    folder = resources.files("plant_emulator") / "scenarios"
    return sorted(p.name[:-5] for p in folder.iterdir() if p.name.endswith(".yaml"))


def yaml_problem(exc: yaml.YAMLError) -> str:
    """A YAML error as a message's tail: where (line, column) and what."""
    mark = getattr(exc, "problem_mark", None)
    at = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
    return f"malformed YAML{at}: {getattr(exc, 'problem', None) or type(exc).__name__}"


def parse_override(text: str) -> tuple[str, Any]:
    """``KEY=VALUE`` (``vehicle.mass_kg=1250``, ``road.mu=[[0, 0.9], [40, 0.2]]``): a dotted key
    into the scenario's YAML and a YAML value; ValueError if it is not of that form."""
    key, sep, value = text.partition("=")
    if not sep or not key.strip():
        raise ValueError(f"expected KEY=VALUE (e.g. vehicle.mass_kg=1250), got {text!r}")
    try:
        return key.strip(), yaml.safe_load(value)
    except yaml.YAMLError:
        raise ValueError(f"{key.strip()}: {value!r} is not a YAML value") from None


def apply_overrides(raw: Any, overrides: Mapping[str, Any]) -> Any:
    """The scenario's YAML data with each dotted key set to its value (sections made as
    needed); the schema then judges the keys and values as if the file held them."""
    if not overrides:
        return raw
    data = copy.deepcopy(raw) if isinstance(raw, dict) else {}
    for key, value in overrides.items():
        *sections, leaf = key.split(".")
        node = data
        for section in sections:
            if not isinstance(node.get(section), dict):
                node[section] = {}
            node = node[section]
        node[leaf] = value
    return data


#: The digest's width [bits]: the RunControl signal that carries it.
DIGEST_BITS = 20


def scenario_digest(data: Mapping[str, Any]) -> int:
    """A scenario's checked YAML data (overrides applied) as a nonzero ``DIGEST_BITS``-bit
    number (CRC-32's low bits): equal data, equal digests."""
    text = json.dumps(data, sort_keys=True, default=str).encode()
    return zlib.crc32(text) % ((1 << DIGEST_BITS) - 1) + 1


def shipped_scenario_with(digest: int) -> str | None:
    """The shipped scenario, unchanged, whose digest this is (None if none is)."""
    return _shipped_digests().get(digest)


@functools.cache
def _shipped_digests() -> dict[int, str]:
    """Each shipped scenario's digest, its name (the first by name where two agree): package
    data, read once a process."""
    found: dict[int, str] = {}
    for name in shipped_scenarios():
        found.setdefault(load_scenario(name).digest, name)
    return found


def load_scenario(name_or_path: str, overrides: Mapping[str, Any] | None = None) -> Scenario:
    """Load and validate a scenario, with ``overrides`` (dotted key -> value) set over its
    YAML; raise ScenarioError with a one-line message."""
    path = scenario_path(name_or_path)

    def fail(key: str, why: str) -> None:
        raise ScenarioError(f"{path}: {key}: {why}" if key else f"{path}: {why}")

    if not path.is_file():
        known = ", ".join(shipped_scenarios())
        raise ScenarioError(f"{path}: no such scenario file (shipped scenarios: {known})")
    try:
        raw = yaml.safe_load(path.read_text(encoding="utf-8"))
    except (yaml.YAMLError, UnicodeDecodeError) as exc:
        raise ScenarioError(f"{path}: {yaml_problem(exc)}") from None
    data = _check(apply_overrides(raw, overrides or {}), _SCHEMA, "", fail)
    digest = scenario_digest(data)
    for key in _REQUIRED:
        if key not in data:
            fail(key, "missing required key")
    _non_negative(data, ("initial_speed_kmh", "exit_speed_kmh", "max_time_s"), fail)
    if data["initial_speed_kmh"] <= 0.0:
        fail("initial_speed_kmh", "must be positive")
    if data["exit_speed_kmh"] <= 0.0:
        fail("exit_speed_kmh", "must be positive (slip is undefined at standstill)")
    if data["exit_speed_kmh"] >= data["initial_speed_kmh"]:
        fail("exit_speed_kmh", "must be below initial_speed_kmh")
    road = data["road"]
    if "mu" in road and ("mu_left" in road or "mu_right" in road):
        fail("road", "give either mu or mu_left/mu_right, not both")
    if "mu" not in road and not ("mu_left" in road and "mu_right" in road):
        fail("road", "missing mu (or both mu_left and mu_right)")
    driver = data["driver"]
    for key in ("brake_torque_front_nm", "brake_torque_rear_nm"):
        if key not in driver:
            fail(f"driver.{key}", "missing required key")
    _non_negative(driver, ("brake_torque_front_nm", "brake_torque_rear_nm"), fail, "driver.")
    if driver.get("steering", "fixed") not in STEERING:
        fail("driver.steering", f"expected one of: {', '.join(STEERING)}")
    for key in ("heading_gain", "yaw_rate_gain", "max_steer_deg", "steer_lag_s"):
        if key in driver and (driver[key] < 0.0 or (key == "steer_lag_s" and driver[key] == 0.0)):
            fail(f"driver.{key}", "must be positive" if key == "steer_lag_s" else "must not be negative")
    for section in ("vehicle", "actuator"):
        for key, value in data.get(section, {}).items():
            if value < 0.0 or (value == 0.0 and key not in _MAY_BE_ZERO):
                fail(f"{section}.{key}", "must not be negative" if key in _MAY_BE_ZERO else "must be positive")
    for ctrl, pair in data.get("gains", {}).items():
        for i, gain in enumerate(pair):
            if gain < 0.0:
                fail(f"gains.{ctrl}[{i}]", "must not be negative")
    front, rear = driver.pop("brake_torque_front_nm"), driver.pop("brake_torque_rear_nm")
    vehicle = VehicleParams(**data.get("vehicle", {}))
    left, right = road.get("mu_left", road.get("mu")), road.get("mu_right", road.get("mu"))
    sensors = _sensors(data.get("sensors", {}), data.get("faults", ()), fail)
    return Scenario(
        name=data["name"],
        description=data.get("description", ""),
        initial_speed_mps=data["initial_speed_kmh"] * KMH,
        exit_speed_mps=data["exit_speed_kmh"] * KMH,
        road=Road(left, right, vehicle.lf_m, vehicle.lr_m, road.get("grade", ((0.0, 0.0),))),
        driver_torque_nm=(front, front, rear, rear),
        driver=DriverParams(**driver),
        gains=data.get("gains", {}),
        max_time_s=data.get("max_time_s", 60.0),
        vehicle=vehicle,
        actuator=ActuatorParams(**data.get("actuator", {})),
        sensors=sensors,
        source=str(path),
        digest=digest,
    )
