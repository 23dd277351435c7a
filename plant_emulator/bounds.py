"""Closed-form stops: the physical bound BD_min and the locked-wheel stop.

Both solve m dv/dt = -F - k v^2 (tire force F constant, aerodynamic drag k v^2) in
closed form: BD = m/(2k) ln((F + k v0^2) / (F + k ve^2)), or m (v0^2 - ve^2) / (2F)
without drag.
"""

from __future__ import annotations

import math

from plant_emulator.scenario import Scenario
from plant_emulator.tire import peak_force_x, tire_force_x
from plant_emulator.vehicle import GRAVITY, VehicleParams, wheel_loads


def constant_force_stop_distance(params: VehicleParams, force_n: float, v0_mps: float, v_exit_mps: float) -> float:
    """Distance [m] to slow from v0 to v_exit under a constant tire force plus aero drag."""
    k = 0.5 * params.air_density_kgm3 * params.drag_area_m2
    m = params.mass_kg
    if k == 0.0:
        return m * (v0_mps**2 - v_exit_mps**2) / (2.0 * force_n)
    return m / (2.0 * k) * math.log((force_n + k * v0_mps**2) / (force_n + k * v_exit_mps**2))


def peak_braking_force(scenario: Scenario) -> float:
    """Sum of every tire's peak force mu_i * D_x(Fz_i) [N] in straight braking.

    D_x is linear in Fz (eq. 2), and longitudinal load transfer moves load within each side,
    so the sum does not depend on the deceleration: static loads give it exactly.
    """
    fz = wheel_loads(scenario.vehicle, 0.0, 0.0)
    mu = scenario.road.mu(0.0)
    return sum(peak_force_x(f, m) for f, m in zip(fz, mu, strict=True))


def bd_min(scenario: Scenario) -> float:
    """The scenario's physical bound [m]: the same plant with every tire held at its peak
    force, aerodynamic drag included (rolling resistance acts through the tire, so a tire
    at its peak already carries it)."""
    return constant_force_stop_distance(
        scenario.vehicle, peak_braking_force(scenario), scenario.initial_speed_mps, scenario.exit_speed_mps
    )


def locked_wheel_force(scenario: Scenario) -> float:
    """Sum of the four locked tires' force |mu Fx(-1, Fz)| [N] at the loads the steady
    deceleration itself produces (a fixed point of load transfer)."""
    params, mu = scenario.vehicle, scenario.road.mu(0.0)
    force = 0.0
    for _ in range(50):
        fz = wheel_loads(params, -force / params.mass_kg, 0.0)
        new = sum(-tire_force_x(-1.0, f, m) for f, m in zip(fz, mu, strict=True))
        if abs(new - force) < 1e-9:
            break
        force = new
    return force


def locked_wheel_distance(scenario: Scenario) -> float:
    """Closed-form distance [m] of a stop on four locked wheels."""
    return constant_force_stop_distance(
        scenario.vehicle, locked_wheel_force(scenario), scenario.initial_speed_mps, scenario.exit_speed_mps
    )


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
