"""Brake hydraulics of an ABS modulator: per wheel an inlet valve (normally open) between
the master cylinder and the caliper and an outlet valve (normally closed) between the
caliper and a low-pressure accumulator, which a return pump empties.

Valve modes: apply (inlet open, outlet closed), hold (both closed), dump (inlet closed,
outlet open). Flow through an open valve is orifice flow, Q = c sqrt(dp); the caliper is a
compliance, dV = C dp; the brake torque is the brake gain times the caliper pressure.
Pure functions here; the actuator in :mod:`plant_emulator.actuators` holds the state.
Pressures in bar, volumes in cm^3, flows in cm^3/s.
"""

from __future__ import annotations

import math

APPLY, HOLD, DUMP = 0, 1, 2  # the DBC's ValveMode values
VALVE_MODES = {"apply": APPLY, "hold": HOLD, "dump": DUMP}


def orifice_flow(coeff: float, dp_bar: float) -> float:
    """Flow [cm^3/s] through an orifice with flow coefficient ``coeff`` [cm^3/(s sqrt(bar))]
    at pressure difference dp (Q = c sqrt(dp), the turbulent orifice equation, with sign)."""
    return math.copysign(coeff * math.sqrt(abs(dp_bar)), dp_bar)


def pressure_through_orifice(p_bar: float, p_source_bar: float, coeff: float, compliance: float, h: float) -> float:
    """Caliper pressure after h [s] of orifice flow to or from a source at constant pressure.

    C dp/dt = c sqrt(p_s - p) has the exact solution sqrt(p_s - p(t)) = sqrt(p_s - p0) - c t / (2 C):
    the pressure reaches the source's in finite time and never overshoots it, at any step.
    """
    dp0 = p_source_bar - p_bar
    root = math.sqrt(abs(dp0)) - coeff * h / (2.0 * compliance)
    return p_source_bar - math.copysign(root * root, dp0) if root > 0.0 else p_source_bar


def accumulator_pressure(volume_cm3: float, preload_bar: float, stiffness_bar_per_cm3: float) -> float:
    """Pressure [bar] of a spring-loaded low-pressure accumulator holding ``volume_cm3``."""
    return preload_bar + stiffness_bar_per_cm3 * volume_cm3


def master_pressure(driver_torque_nm: float, brake_gain_nm_per_bar: float) -> float:
    """The master cylinder pressure [bar] that gives the driver's torque at a wheel."""
    return driver_torque_nm / brake_gain_nm_per_bar
