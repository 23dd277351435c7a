"""Brake hydraulics of an ABS modulator: per wheel an inlet valve (normally open) between
the master cylinder and the caliper and an outlet valve (normally closed) between the
caliper and a low-pressure accumulator, which a return pump empties.

Valve modes: apply (inlet open, outlet closed), hold (both closed), dump (inlet closed,
outlet open). Flow through an open valve is orifice flow, Q = c sqrt(dp); the caliper is a
compliance, dV = C dp; the brake torque is the brake gain times the caliper pressure.
Pure functions here; the actuator in :mod:`abs_hil.core.actuators` holds the state.
Pressures in bar, volumes in cm^3, flows in cm^3/s.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from abs_hil.core.compiled import compiled
from abs_hil.core.layout import offsets, size

APPLY, HOLD, DUMP = 0, 1, 2  # the modulator's modes; the contract's ValveMode tables must match (codec)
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


class ModulatorState(NamedTuple):
    """The modulator's state vector (slot widths; see core/layout.py). One array, so that the
    compiled step takes few arguments: numba's dispatch costs about 0.1 us per argument."""

    pressure: int = 4  # caliper pressure [bar], FL..RR
    torque: int = 4  # brake torque [N m], FL..RR
    accumulator: int = 2  # accumulator volume [cm^3], per circuit


STATE = offsets(ModulatorState)
STATE_SIZE = size(ModulatorState)


class ModulatorParams(NamedTuple):
    """The modulator's parameter vector (slot widths)."""

    master: int = 4  # master cylinder pressure [bar] per wheel
    gain: int = 4  # brake gain [N m/bar] per wheel
    compliance: int = 4  # caliper compliance [cm^3/bar] per wheel
    inlet: int = 1  # inlet valve flow coefficient [cm^3/(s sqrt(bar))]
    outlet: int = 1  # outlet valve flow coefficient [cm^3/(s sqrt(bar))]
    acc_capacity: int = 1  # accumulator capacity [cm^3]
    acc_preload: int = 1  # accumulator preload [bar]
    acc_stiffness: int = 1  # accumulator stiffness [bar/cm^3]
    pump_flow: int = 1  # return pump flow [cm^3/s]
    max_torque: int = 1  # the caliper's torque limit [N m]


PARAMS = offsets(ModulatorParams)
PARAMS_SIZE = size(ModulatorParams)


@compiled
def modulator_step(state: np.ndarray, modes: np.ndarray, params: np.ndarray, h: float) -> tuple[float, ...]:
    """One step h [s] of the four calipers and two accumulators under the valve modes (an
    integer array), in place on ``state`` (torque = gain x pressure clipped to
    [0, max_torque]); returns the torque applied over the step (trapezoid) [N m]."""
    applied = np.empty(4)
    for i in range(4):
        c, pc, before = params[PARAMS.compliance + i], state[STATE.pressure + i], state[STATE.torque + i]
        if modes[i] == APPLY:
            pc = pressure_through_orifice(pc, params[PARAMS.master + i], params[PARAMS.inlet], c, h)
        elif modes[i] == DUMP:
            k = STATE.accumulator + CIRCUIT[i]
            room = params[PARAMS.acc_capacity] - state[k]
            p_acc = accumulator_pressure(state[k], params[PARAMS.acc_preload], params[PARAMS.acc_stiffness])
            if pc > p_acc and room > 0.0:
                new = pressure_through_orifice(pc, p_acc, params[PARAMS.outlet], c, h)
                new = max(new, pc - room / c)  # a full accumulator takes no more
                state[k] += c * (pc - new)
                pc = new
        state[STATE.pressure + i] = pc
        state[STATE.torque + i] = min(max(params[PARAMS.gain + i] * pc, 0.0), params[PARAMS.max_torque])
        applied[i] = 0.5 * (before + state[STATE.torque + i])
    for k in range(STATE.accumulator, STATE.accumulator + 2):
        state[k] = max(0.0, state[k] - params[PARAMS.pump_flow] * h)
    return applied[0], applied[1], applied[2], applied[3]


@compiled
def modulator_steps(state: np.ndarray, modes: np.ndarray, params: np.ndarray, h: float, n: int) -> None:
    """``n`` steps of ``modulator_step`` under the same valve modes, in one call."""
    for _ in range(n):
        modulator_step(state, modes, params, h)
