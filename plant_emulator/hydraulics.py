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

import numpy as np

from plant_emulator.compiled import compiled

APPLY, HOLD, DUMP = 0, 1, 2  # the DBC's ValveMode values
VALVE_MODES = {"apply": APPLY, "hold": HOLD, "dump": DUMP}


@compiled
def orifice_flow(coeff: float, dp_bar: float) -> float:
    """Flow [cm^3/s] through an orifice with flow coefficient ``coeff`` [cm^3/(s sqrt(bar))]
    at pressure difference dp (Q = c sqrt(dp), the turbulent orifice equation, with sign)."""
    return math.copysign(coeff * math.sqrt(abs(dp_bar)), dp_bar)


@compiled
def pressure_through_orifice(p_bar: float, p_source_bar: float, coeff: float, compliance: float, h: float) -> float:
    """Caliper pressure after h [s] of orifice flow to or from a source at constant pressure.

    C dp/dt = c sqrt(p_s - p) has the exact solution sqrt(p_s - p(t)) = sqrt(p_s - p0) - c t / (2 C):
    the pressure reaches the source's in finite time and never overshoots it, at any step.
    """
    dp0 = p_source_bar - p_bar
    root = math.sqrt(abs(dp0)) - coeff * h / (2.0 * compliance)
    return p_source_bar - math.copysign(root * root, dp0) if root > 0.0 else p_source_bar


@compiled
def accumulator_pressure(volume_cm3: float, preload_bar: float, stiffness_bar_per_cm3: float) -> float:
    """Pressure [bar] of a spring-loaded low-pressure accumulator holding ``volume_cm3``."""
    return preload_bar + stiffness_bar_per_cm3 * volume_cm3


@compiled
def master_pressure(driver_torque_nm: float, brake_gain_nm_per_bar: float) -> float:
    """The master cylinder pressure [bar] that gives the driver's torque at a wheel."""
    return driver_torque_nm / brake_gain_nm_per_bar


#: The circuit (diagonal split) of each wheel FL, FR, RL, RR: FL+RR on 0, FR+RL on 1.
CIRCUIT = (0, 1, 1, 0)


@compiled
def modulator_step(
    pressure: np.ndarray,
    accumulator: np.ndarray,
    torque: np.ndarray,
    modes: tuple[int, int, int, int],
    master_bar: tuple[float, float, float, float],
    gain: tuple[float, float, float, float],
    compliance: tuple[float, float, float, float],
    inlet_coeff: float,
    outlet_coeff: float,
    accumulator_capacity_cm3: float,
    accumulator_preload_bar: float,
    accumulator_stiffness_bar_per_cm3: float,
    pump_flow_cm3_per_s: float,
    max_torque_nm: float,
    h: float,
) -> tuple[float, float, float, float]:
    """One step h [s] of the four calipers and two accumulators under the given valve modes,
    in place (pressure [bar], accumulator [cm^3], torque = gain x pressure clipped to
    [0, max_torque] [N m]); returns the torque applied over the step (trapezoid)."""
    applied = np.empty(4)
    for i in range(4):
        c, pc, before = compliance[i], pressure[i], torque[i]
        if modes[i] == APPLY:
            pc = pressure_through_orifice(pc, master_bar[i], inlet_coeff, c, h)
        elif modes[i] == DUMP:
            k = CIRCUIT[i]
            room = accumulator_capacity_cm3 - accumulator[k]
            p_acc = accumulator_pressure(accumulator[k], accumulator_preload_bar, accumulator_stiffness_bar_per_cm3)
            if pc > p_acc and room > 0.0:
                new = pressure_through_orifice(pc, p_acc, outlet_coeff, c, h)
                new = max(new, pc - room / c)  # a full accumulator takes no more
                accumulator[k] += c * (pc - new)
                pc = new
        pressure[i] = pc
        torque[i] = min(max(gain[i] * pc, 0.0), max_torque_nm)
        applied[i] = 0.5 * (before + torque[i])
    for k in range(2):
        accumulator[k] = max(0.0, accumulator[k] - pump_flow_cm3_per_s * h)
    return applied[0], applied[1], applied[2], applied[3]
