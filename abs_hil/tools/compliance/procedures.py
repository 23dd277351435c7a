"""The test procedures: which stops each runs, and what it measures on them.

A procedure is split into units, each a short sequence of stops that depend on one another
(a k test's increments of brake force, a transition's run-up that finds where the surface
must change); units are independent, so they can run on a Dask cluster. Every stop is the
vehicle data's base scenario with values set over it, run by a :data:`StopRunner`: the
offline loop here, or the realtime nodes over a bus (the CLI's).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from abs_hil.core.kpi import longest_lock_above
from abs_hil.nodes.loop import RunConfig, RunResult, simulate
from abs_hil.tools.compliance import criteria as c
from abs_hil.tools.compliance.vehicle import VehicleData
from plant_emulator.scenario import load_scenario

#: The procedures, in report order, with what each covers.
PROCEDURES = {
    "adhesion": "R13-H Annex 6, 5.2 and Appendix 2: adhesion utilisation epsilon = z_AL / k_M",
    "lock": "R13-H Annex 6, 5.3.1: no wheel lock on full application, 40 km/h and 0.8 v_max",
    "transitions": "R13-H Annex 6, 5.3.2 and 5.3.3: high-to-low and low-to-high adhesion",
    "split": "R13-H Annex 6, 5.3.4, 5.3.5 and Appendix 3: split adhesion",
    "fmvss": "FMVSS 135 S7.5 cold effectiveness and S7.8 ABS functional failure",
}
#: Bisection steps of a search for the largest brake force without lock, after bracketing:
#: the force is then known to 1/256 of its bracket (a factor of two), 0.4 %.
SEARCH_STEPS = 8
#: Steps of halving the force from full until a stop does not lock (full / 2^6 at most).
BRACKET_STEPS = 6
#: Where a transition's run-up starts: this much above the speed at the change of surface.
RUN_UP_KMH = 10.0
#: The low-to-high transition happens at this speed (R13-H Annex 6, 5.3.3: about 50 km/h).
LOW_TO_HIGH_KMH = 50.0
#: Low-to-high: the deceleration must reach this share of the high surface's own (the same
#: controller's stop on the high surface alone, its mean below the transition speed) ...
RISE_SHARE = 0.9
#: ... within this time of the change [s] (our reading of "within a reasonable time").
RISE_TIME_S = 1.0
#: ... judged on its mean over this window [s], which smooths ABS's pressure cycles.
RISE_WINDOW_S = 0.1
#: Our reading of "shall not deviate from its initial course" on a uniform surface [m].
COURSE_LIMIT_M = 0.5
#: FMVSS 135's test speed [km/h] and the speed its stops are run down to.
FMVSS_SPEED_KMH = 100.0
STANDSTILL_KMH = 0.5
#: Series kept for the figures: every n-th control period.
FIGURE_EVERY = 10

StopRunner = Callable[["Stop"], RunResult]


@dataclass(frozen=True)
class Stop:
    """One stop: the base scenario with ``overrides`` over it, ABS on or failed (base braking)."""

    name: str
    overrides: dict[str, Any]
    abs_on: bool = True


@dataclass(frozen=True)
class Unit:
    """A unit of a procedure: ``kind`` in one load state, with its ``surface`` and ``speed_kmh``."""

    kind: str
    load: str
    surface: str = ""
    axle: str = ""
    speed_kmh: float = 0.0

    @property
    def key(self) -> str:
        parts = [self.kind, self.load, self.surface, self.axle, f"{self.speed_kmh:g}" if self.speed_kmh else ""]
        return "-".join(p for p in parts if p)


@dataclass(frozen=True)
class OfflineRunner:
    """Stops in the offline loop with one controller setup (``none`` when the ABS is failed)."""

    base_scenario: str
    config: RunConfig

    def __call__(self, stop: Stop) -> RunResult:
        cfg = self.config if stop.abs_on else replace(self.config, controller="none", gains=None)
        return simulate(load_scenario(self.base_scenario, stop.overrides), cfg)


def units_for(procedures: list[str], loads: list[str], data: VehicleData) -> list[Unit]:
    """The units the chosen procedures need in the chosen load states (split needs the k
    tests and z_AL of both surfaces: its limit is made of k_H and k_L)."""
    needed = set(procedures) | ({"adhesion"} if "split" in procedures else set())
    units: list[Unit] = []
    for load in loads:
        if "adhesion" in needed:
            for surface in ("high", "low"):
                units += [Unit("k", load, surface, axle) for axle in ("front", "rear")]
                units.append(Unit("z_al", load, surface))
        if "lock" in needed:
            for surface in ("high", "low"):
                units += [Unit("lock", load, surface, speed_kmh=v) for v in (40.0, data.high_speed_kmh)]
        if "transitions" in needed:
            units += [Unit("high_to_low", load, speed_kmh=v) for v in (40.0, data.high_speed_kmh)]
            units.append(Unit("low_to_high", load, speed_kmh=LOW_TO_HIGH_KMH))
        if "split" in needed:
            units.append(Unit("split", load))
        if "fmvss" in needed:
            units += [Unit("cold", load), Unit("abs_failure", load)]
    return units


def _stop(data: VehicleData, unit: Unit, name: str, v0_kmh: float, exit_kmh: float, road: dict, **extra: Any) -> Stop:
    front, rear = data.full_force
    overrides = {
        "name": f"{unit.key}-{name}",
        "description": f"{name} ({unit.load})",
        "initial_speed_kmh": v0_kmh,
        "exit_speed_kmh": exit_kmh,
        "road": road,
        "driver.brake_torque_front_nm": front,
        "driver.brake_torque_rear_nm": rear,
        "max_time_s": 60.0,
        **data.overrides(unit.load),
    }
    abs_on = extra.pop("abs_on", True)
    return Stop(overrides["name"], overrides | extra, abs_on)


def _figure(result: RunResult, r_eff_m: float) -> dict[str, list]:
    s = result.series
    keep = slice(None, None, FIGURE_EVERY)
    return {
        "t": s["t"][keep].tolist(),
        "speed_kmh": c.kmh(s["speed"][keep]).tolist(),
        "wheel_kmh": c.kmh(s["omega"][keep] * r_eff_m).tolist(),
        "slip": s["slip"][keep].tolist(),
        "psi_deg": np.degrees(s["psi"][keep]).tolist(),
        "y_m": s["y"][keep].tolist(),
        "steer_rad": s["steer"][keep].tolist(),
    }


def _abs_cycling(result: RunResult, data: VehicleData) -> dict[str, Any]:
    """The evidence that the ABS cycled in the z_AL window (45 to 15 km/h): per wheel its
    modulations and the share of the window its torque was the ABS's, not the driver's
    (criteria.abs_control_share); ``abs_cycled`` if that share was enough on every wheel."""
    s = result.series
    speed_kmh = c.kmh(s["speed"])
    start, end = (c.crossing_time(s["t"], speed_kmh, v) for v in c.Z_AL_SPEEDS_KMH)
    if start is None or end is None:
        return {"modulations": None, "abs_share": None, "abs_cycled": False}
    window = (s["t"] >= start) & (s["t"] <= end)
    demand = (data.full_force[0],) * 2 + (data.full_force[1],) * 2
    torque = s["brake_torque"][window]
    modulations = [c.modulations(torque[:, i], demand[i]) for i in range(4)]
    share = [round(c.abs_control_share(torque[:, i], demand[i]), 3) for i in range(4)]
    return {"modulations": modulations, "abs_share": share, "abs_cycled": min(share) >= c.ABS_CONTROL_SHARE}


def _lock_s(result: RunResult, after_s: float = -1.0) -> float:
    s = result.series
    window = s["t"] >= after_s
    return longest_lock_above(s["t"][window], c.kmh(s["speed"][window]), s["slip"][window], c.LOCK_ALLOWED_BELOW_KMH)


@dataclass
class UnitResult:
    """What a unit measured: numbers for the criteria, a figure's series, the stops it ran."""

    unit: Unit
    values: dict[str, Any] = field(default_factory=dict)
    figure: dict[str, list] | None = None
    stops: int = 0
    wall_s: float = 0.0


def run_unit(unit: Unit, data: VehicleData, run: StopRunner) -> UnitResult:
    """Run one unit's stops and measure them."""
    out = UnitResult(unit)

    def go(stop: Stop) -> RunResult:
        result = run(stop)
        out.stops += 1
        out.wall_s += result.wall_s
        return result

    r_eff = data.vehicle(unit.load).r_eff_m
    mu = data.surfaces
    if unit.kind == "k":
        _k_test(unit, data, go, out, r_eff)
    elif unit.kind == "z_al":
        result = go(_stop(data, unit, "z_al", 55.0, 10.0, {"mu": mu[unit.surface]}))
        t = c.time_between(result.series["t"], c.kmh(result.series["speed"]), *c.Z_AL_SPEEDS_KMH)
        out.values = {"t_s": t, "z_al": None if t is None else c.braking_rate(c.Z_AL_CONSTANT, t)}
        out.values |= _abs_cycling(result, data)
        out.figure = _figure(result, r_eff)
    elif unit.kind == "lock":
        result = go(_stop(data, unit, "full", unit.speed_kmh, 5.0, {"mu": mu[unit.surface]}))
        out.values = {"max_lock_s": _lock_s(result), "distance_m": result.kpis.bd_m}
        out.figure = _figure(result, r_eff)
    elif unit.kind in ("high_to_low", "low_to_high"):
        _transition(unit, data, go, out, r_eff)
    elif unit.kind == "split":
        _split(unit, data, go, out, r_eff)
    elif unit.kind == "cold":
        result = go(_stop(data, unit, "cold", FMVSS_SPEED_KMH, STANDSTILL_KMH, {"mu": mu["fmvss"]}))
        out.values = {"distance_m": result.kpis.bd_m, "max_lock_s": _lock_s(result)}
        out.figure = _figure(result, r_eff)
    elif unit.kind == "abs_failure":
        _abs_failure(unit, data, go, out, r_eff)
    else:
        raise ValueError(f"unknown unit {unit.kind!r}")
    return out


def _largest_without_lock(trial: Callable[[float], tuple[bool, Any]]) -> list[tuple[float, bool, Any]]:
    """Every trial of a search for the largest brake force (a fraction of full) whose stop does
    not lock: full force first, then halved until one does not lock, then bisected."""
    trials = []
    locked, value = trial(1.0)
    trials.append((1.0, locked, value))
    if not locked:
        return trials
    low, high = None, 1.0
    for _ in range(BRACKET_STEPS):
        fraction = high / 2.0
        locked, value = trial(fraction)
        trials.append((fraction, locked, value))
        if not locked:
            low = fraction
            break
        high = fraction
    if low is None:
        return trials
    for _ in range(SEARCH_STEPS):
        fraction = 0.5 * (low + high)
        locked, value = trial(fraction)
        trials.append((fraction, locked, value))
        low, high = (low, fraction) if locked else (fraction, high)
    return trials


def _k_test(unit: Unit, data: VehicleData, go: Callable, out: UnitResult, r_eff: float) -> None:
    """App. 2, 1.2: one axle braked, ABS off, from 50 km/h; the braking rate from 40 to 20 km/h at
    increasing force; wheel lock is allowed below 20 km/h only."""
    front, rear = data.full_force
    best: dict[str, Any] = {}

    def trial(fraction: float) -> tuple[bool, float | None]:
        torque = {
            "driver.brake_torque_front_nm": front * fraction if unit.axle == "front" else 0.0,
            "driver.brake_torque_rear_nm": rear * fraction if unit.axle == "rear" else 0.0,
        }
        stop = _stop(data, unit, f"k-{fraction:.4f}", 50.0, 19.0, {"mu": data.surfaces[unit.surface]}, abs_on=False)
        result = go(replace(stop, overrides=stop.overrides | torque))
        s = result.series
        speed = c.kmh(s["speed"])
        locked = longest_lock_above(s["t"], speed, s["slip"], c.K_TEST_SPEEDS_KMH[1]) > 0.0
        t = c.time_between(s["t"], speed, *c.K_TEST_SPEEDS_KMH)
        if not locked and t is not None and (not best or t < best["t"]):
            best.update(t=t, figure=_figure(result, r_eff))
        return locked, t

    trials = _largest_without_lock(trial)
    times = [t for _, locked, t in trials if not locked and t is not None]
    values: dict[str, Any] = {"trials": [[f, locked, t] for f, locked, t in trials]}
    if times:
        t_m = c.mean_of_fastest(times)
        values |= {"t_min_s": min(times), "t_m_s": t_m, "z_m": c.braking_rate(c.K_TEST_CONSTANT, t_m)}
        out.figure = best["figure"]
    out.values = values


def _transition(unit: Unit, data: VehicleData, go: Callable, out: UnitResult, r_eff: float) -> None:
    """5.3.2 / 5.3.3: a run-up on the first surface finds where the vehicle, ABS cycling, passes
    the transition speed; the stop then changes surface there."""
    first, second = ("high", "low") if unit.kind == "high_to_low" else ("low", "high")
    mu_first, mu_second = data.surfaces[first], data.surfaces[second]
    v0 = unit.speed_kmh + RUN_UP_KMH
    run_up = go(_stop(data, unit, "run-up", v0, 5.0, {"mu": mu_first}))
    s = run_up.series
    t_jump = c.crossing_time(s["t"], c.kmh(s["speed"]), unit.speed_kmh)
    jump_m = float(np.interp(t_jump, s["t"], s["x"]))
    result = go(_stop(data, unit, "transition", v0, 5.0, {"mu": [[0.0, mu_first], [round(jump_m, 4), mu_second]]}))
    r = result.series
    crossed = np.flatnonzero(r["x"] >= jump_m)
    t_cross = float(r["t"][crossed[0]]) if crossed.size else float(r["t"][-1])
    out.values = {
        "jump_m": jump_m,
        "t_cross_s": t_cross,
        "max_lock_after_s": _lock_s(result, t_cross),
        "max_abs_y_m": float(np.abs(r["y"]).max()),
    }
    if unit.kind == "low_to_high":
        reference = go(_stop(data, unit, "reference", v0, 5.0, {"mu": mu_second}))
        rs = reference.series
        speed = c.kmh(rs["speed"])
        window = (speed <= unit.speed_kmh) & (speed > c.LOCK_ALLOWED_BELOW_KMH)
        high_decel = float(-rs["ax"][window].mean())
        samples = max(1, round(RISE_WINDOW_S / result.config.control_period_s))
        decel = c.moving_mean(-r["ax"], samples)
        reached = c.first_time_reaching(r["t"], decel, RISE_SHARE * high_decel, t_cross)
        out.values |= {"high_decel_mps2": high_decel, "rise_time_s": None if reached is None else reached - t_cross}
    out.figure = _figure(result, r_eff)


def _split(unit: Unit, data: VehicleData, go: Callable, out: UnitResult, r_eff: float) -> None:
    """5.3.4 / App. 3: left wheels on the high surface, right on the low, from 50 km/h; the driver
    holds the heading within the steering-wheel angle the appendix allows (240 degrees)."""
    road = {"mu_left": data.surfaces["high"], "mu_right": data.surfaces["low"]}
    stop = _stop(
        data,
        unit,
        "split",
        50.0,
        10.0,
        road,
        **{"driver.steering": "heading_hold", "driver.max_steer_deg": STEERING_LOCK_DEG},
    )
    result = go(stop)
    s = result.series
    t = c.time_between(s["t"], c.kmh(s["speed"]), *c.Z_AL_SPEEDS_KMH)
    wheel_deg = np.degrees(np.abs(s["steer"])) * data.steering_ratio
    first = s["t"] <= s["t"][0] + SPLIT_FIRST_S
    out.values = {
        "t_s": t,
        "z": None if t is None else c.braking_rate(c.Z_AL_CONSTANT, t),
        "steering_first_2s_deg": float(wheel_deg[first].max()),
        "steering_max_deg": float(wheel_deg.max()),
        "max_abs_y_m": float(np.abs(s["y"]).max()),
        "boundary_m": data.vehicle(unit.load).tw_m + data.tyre_width_m / 2.0,
        "max_lock_s": _lock_s(result),
        "heading_deviation_deg": result.kpis.heading_deviation_deg,
        "max_yaw_rate_dps": result.kpis.max_yaw_rate_dps,
    }
    out.figure = _figure(result, r_eff)


#: App. 3: steering correction within 120 degrees in the first 2 s and 240 degrees in all.
SPLIT_FIRST_S = 2.0
SPLIT_FIRST_DEG = 120.0
SPLIT_TOTAL_DEG = 240.0
#: The split test's driver steers as far as needed, up to the rack's end (road-wheel angle
#: [deg]): well past what the appendix allows, so that a controller needing more fails.
STEERING_LOCK_DEG = 30.0


def _abs_failure(unit: Unit, data: VehicleData, go: Callable, out: UnitResult, r_eff: float) -> None:
    """S7.8: the ABS failed (base braking), the driver's best effort: the largest force on the
    pedal without a lock longer than 0.1 s above 15 km/h, from 100 km/h on the skid pad."""
    front, rear = data.full_force
    kept: dict[str, Any] = {}

    def trial(fraction: float) -> tuple[bool, float]:
        torque = {"driver.brake_torque_front_nm": front * fraction, "driver.brake_torque_rear_nm": rear * fraction}
        stop = _stop(
            data, unit, f"abs-failed-{fraction:.4f}", FMVSS_SPEED_KMH, STANDSTILL_KMH, {"mu": data.surfaces["fmvss"]}
        )
        result = go(replace(stop, overrides=stop.overrides | torque, abs_on=False))
        lock = _lock_s(result)
        locked = lock > c.MAX_LOCK_S
        if not locked and (not kept or result.kpis.bd_m < kept["distance_m"]):
            kept.update(distance_m=result.kpis.bd_m, fraction=fraction, max_lock_s=lock, figure=_figure(result, r_eff))
        return locked, result.kpis.bd_m

    trials = _largest_without_lock(trial)
    out.values = {"trials": [[f, locked, d] for f, locked, d in trials]}
    if kept:
        out.figure = kept.pop("figure")
        out.values |= kept
