"""Closed-form stops: the physical bound BD_min and the locked-wheel stop.

Both solve m dv/dt = -F - k v^2 (tire force F constant, aerodynamic drag k v^2) in
closed form: BD = m/(2k) ln((F + k v0^2) / (F + k ve^2)), or m (v0^2 - ve^2) / (2F)
without drag. On a grade F also carries the weight's slope component m g sin(theta), and
the tires' loads (so their peak force) the normal part m g cos(theta).
"""

from __future__ import annotations

import math
from collections.abc import Callable

from abs_hil.core.tire import peak_force_x, tire_force_x
from plant_emulator.scenario import Scenario
from plant_emulator.vehicle import GRAVITY, VehicleParams, grade_angle, wheel_loads


def constant_force_stop_distance(params: VehicleParams, force_n: float, v0_mps: float, v_exit_mps: float) -> float:
    """Distance [m] to slow from v0 to v_exit under a constant tire force plus aero drag."""
    k = 0.5 * params.air_density_kgm3 * params.drag_area_m2
    m = params.mass_kg
    if k == 0.0:
        return m * (v0_mps**2 - v_exit_mps**2) / (2.0 * force_n)
    return m / (2.0 * k) * math.log((force_n + k * v0_mps**2) / (force_n + k * v_exit_mps**2))


def speed_after(params: VehicleParams, force_n: float, v0_mps: float, distance_m: float) -> float:
    """Speed [m/s] after ``distance_m`` under a constant tire force plus aero drag:
    v^2 = (v0^2 + F/k) exp(-2 k d / m) - F/k, or v0^2 - 2 F d / m without drag."""
    k = 0.5 * params.air_density_kgm3 * params.drag_area_m2
    m = params.mass_kg
    if k == 0.0:
        v2 = v0_mps**2 - 2.0 * force_n * distance_m / m
    else:
        v2 = (v0_mps**2 + force_n / k) * math.exp(-2.0 * k * distance_m / m) - force_n / k
    return math.sqrt(max(v2, 0.0))


def _at_own_loads(
    scenario: Scenario, mu: tuple[float, ...], force_of: Callable[[float, float], float], grade: float = 0.0
) -> float:
    """Sum of force_of(Fz_i, mu_i) [N] at the loads that force's own deceleration produces
    (a fixed point of longitudinal load transfer)."""
    params, force = scenario.vehicle, 0.0
    for _ in range(60):
        fz = wheel_loads(params, -force / params.mass_kg, 0.0, grade)
        new = sum(force_of(f, m) for f, m in zip(fz, mu, strict=True))
        if abs(new - force) < 1e-9:
            break
        force = new
    return force


def peak_braking_force(scenario: Scenario, mu: tuple[float, ...] | None = None, grade: float = 0.0) -> float:
    """Sum of every tire's peak force mu_i * D_x(Fz_i) [N] in straight braking. Where front
    and rear of a side share one mu the sum does not depend on the load transfer (D_x is
    linear in Fz); after a mu jump, between the axles, it does, so the loads are solved for."""
    return _at_own_loads(scenario, mu or scenario.road.mu(0.0), peak_force_x, grade)


def locked_wheel_force(scenario: Scenario, mu: tuple[float, ...] | None = None, grade: float = 0.0) -> float:
    """Sum of the four locked tires' force |mu Fx(-1, Fz)| [N] at the loads the steady
    deceleration itself produces."""
    return _at_own_loads(scenario, mu or scenario.road.mu(0.0), lambda f, m: -tire_force_x(-1.0, f, m), grade)


def piecewise_stop_distance(scenario: Scenario, force_at: Callable[[tuple[float, ...], float], float]) -> float:
    """Distance [m] to the exit speed when the tire force depends on the road's mu under
    each wheel and its grade, piecewise constant along the path: the closed form on each
    piece, the slope's share of the weight added to the tires' force."""
    params, road = scenario.vehicle, scenario.road
    x, v, v_exit = 0.0, scenario.initial_speed_mps, scenario.exit_speed_mps
    for end in [*road.breakpoints(), math.inf]:
        grade = road.grade(x + 1e-9)
        force = force_at(road.mu(x + 1e-9), grade) + params.mass_kg * GRAVITY * math.sin(grade_angle(grade))
        if force <= 0.0:
            raise ValueError(f"the grade {grade:g} at {x:g} m is too steep to stop on")
        rest = constant_force_stop_distance(params, force, v, v_exit)
        if x + rest <= end:
            return x + rest
        v, x = speed_after(params, force, v, end - x), end
    raise AssertionError("unreachable: the last piece is unbounded")


def bd_min(scenario: Scenario) -> float:
    """The scenario's physical bound [m]: the same plant with every tire held at its peak
    force on the mu under it, aerodynamic drag included (rolling resistance acts through
    the tire, so a tire at its peak already carries it). After a mu jump this is the
    jump's own bound."""
    return piecewise_stop_distance(scenario, lambda mu, grade: peak_braking_force(scenario, mu, grade))


def locked_wheel_distance(scenario: Scenario) -> float:
    """Closed-form distance [m] of a stop on four locked wheels."""
    return piecewise_stop_distance(scenario, lambda mu, grade: locked_wheel_force(scenario, mu, grade))


def coast_speed(params: VehicleParams, v0_mps: float, t_s: float) -> float:
    """Speed [m/s] after coasting t_s on free-rolling wheels: rolling resistance
    c_rr m g and drag k v^2 decelerate the body and the four wheels' inertia, so
    m_eff dv/dt = -(c_rr m g + k v^2) with m_eff = m + 4 J / r^2."""
    m_eff = params.mass_kg + 4.0 * params.wheel_inertia_kgm2 / params.r_eff_m**2
    f0 = params.rolling_resistance * params.mass_kg * GRAVITY
    k = 0.5 * params.air_density_kgm3 * params.drag_area_m2
    if k == 0.0:
        return v0_mps - f0 / m_eff * t_s
    a = math.sqrt(f0 / k)
    return a * math.tan(math.atan(v0_mps / a) - t_s * math.sqrt(f0 * k) / m_eff)
