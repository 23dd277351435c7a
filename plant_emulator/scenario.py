"""Test scenarios: YAML files validated on load into plain, typed data.

A scenario is named by a file shipped in ``plant_emulator/scenarios`` (``high_mu``) or by
a path to a YAML file. Every error is a :class:`ScenarioError` whose one-line message
names the file and the offending key.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import yaml

from abs_hil.core.actuators import ActuatorParams
from plant_emulator.driver import STEERING, DriverParams
from plant_emulator.road import Profile, Road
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
    source: str = ""

    @property
    def steer_rad(self) -> float:
        """The fixed road-wheel angle (the heading-holding driver starts from it)."""
        return math.radians(self.driver.steer_deg)


_SCHEMA: dict[str, Any] = {
    "name": str,
    "description": str,
    "initial_speed_kmh": float,
    "exit_speed_kmh": float,
    "road": {"mu": "profile", "mu_left": "profile", "mu_right": "profile"},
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
}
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
    if spec == "pair":
        if not (isinstance(value, list) and len(value) == 2):
            fail(where, "expected a pair [K_front, K_rear]")
        return tuple(_check(v, float, f"{where}[{i}]", fail) for i, v in enumerate(value))
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        fail(where, f"expected a number, got {type(value).__name__}")
    if not math.isfinite(value):
        fail(where, "must be a finite number")
    return float(value)


def _profile(value: Any, where: str, fail: Any) -> Profile:
    """A mu, or a piecewise-constant profile [[from_m, mu], ...] starting at 0 m."""
    if not isinstance(value, list):
        mu = _check(value, float, where, fail)
        if mu < 0.0:
            fail(where, "must not be negative")
        return ((0.0, mu),)
    if not value:
        fail(where, "expected a mu or a list of [from_m, mu] pairs")
    out: list[tuple[float, float]] = []
    for i, item in enumerate(value):
        if not (isinstance(item, list) and len(item) == 2):
            fail(f"{where}[{i}]", "expected a pair [from_m, mu]")
        x, mu = (_check(v, float, f"{where}[{i}]", fail) for v in item)
        if mu < 0.0:
            fail(f"{where}[{i}]", "mu must not be negative")
        if (i == 0 and x != 0.0) or (i > 0 and x <= out[-1][0]):
            fail(f"{where}[{i}]", "distances must start at 0 and increase")
        out.append((x, mu))
    return tuple(out)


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


def load_scenario(name_or_path: str) -> Scenario:
    """Load and validate a scenario; raise ScenarioError with a one-line message."""
    path = scenario_path(name_or_path)

    def fail(key: str, why: str) -> None:
        raise ScenarioError(f"{path}: {key}: {why}" if key else f"{path}: {why}")

    if not path.is_file():
        known = ", ".join(shipped_scenarios())
        raise ScenarioError(f"{path}: no such scenario file (shipped scenarios: {known})")
    try:
        raw = yaml.safe_load(path.read_text(encoding="utf-8"))
    except (yaml.YAMLError, UnicodeDecodeError) as exc:
        mark = getattr(exc, "problem_mark", None)
        at = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        problem = getattr(exc, "problem", None) or type(exc).__name__
        raise ScenarioError(f"{path}: malformed YAML{at}: {problem}") from None
    data = _check(raw, _SCHEMA, "", fail)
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
    return Scenario(
        name=data["name"],
        description=data.get("description", ""),
        initial_speed_mps=data["initial_speed_kmh"] * KMH,
        exit_speed_mps=data["exit_speed_kmh"] * KMH,
        road=Road(left, right, vehicle.lf_m, vehicle.lr_m),
        driver_torque_nm=(front, front, rear, rear),
        driver=DriverParams(**driver),
        gains=data.get("gains", {}),
        max_time_s=data.get("max_time_s", 60.0),
        vehicle=vehicle,
        actuator=ActuatorParams(**data.get("actuator", {})),
        source=str(path),
    )
