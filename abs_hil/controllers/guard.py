"""The host's check of a law's command before anything acts on it. A controller may be the
user's own code: whatever its ``step`` returns, only a well-formed command within the
contract's range goes to the actuator; anything else is refused, counted by its cause, and
the cycle goes unanswered, so that the plant's watchdog decides (its base braking), never a
value that was not meant. Saturating a NaN or a negative torque into range would send one
that nobody computed."""

from __future__ import annotations

import math
from numbers import Integral, Real
from typing import Any

from abs_hil.core import hydraulics as hy

#: Why a command was refused, as counted and reported.
NOT_A_COMMAND, NOT_FINITE, NEGATIVE, ABOVE_LIMIT, BAD_VALVE_MODE = (
    "not_a_command",
    "not_finite",
    "negative",
    "above_limit",
    "bad_valve_mode",
)
REFUSAL_CAUSES = (NOT_A_COMMAND, NOT_FINITE, NEGATIVE, ABOVE_LIMIT, BAD_VALVE_MODE)
WHEELS = 4
MODES = frozenset(hy.VALVE_MODES.values())


class ControllerError(RuntimeError):
    """A controller's own code raised: the message names its class, the method and the error."""


def failure(controller: object, method: str, exc: BaseException, t_s: float | None = None) -> ControllerError:
    """The one line that says which controller's code (an instance's, or a class's own
    constructor) failed where, and how."""
    at = "" if t_s is None else f" at t = {t_s:.3f} s"
    name = controller.__name__ if isinstance(controller, type) else type(controller).__name__
    return ControllerError(f"{name}.{method}{at} raised {type(exc).__name__}: {exc}")


def refusal(command: Any, output: str, torque_limit_nm: float) -> str | None:
    """Why ``command`` may not be sent on an output of kind ``output`` (``torque``: four
    torques in [0, ``torque_limit_nm``] N m; ``valve``: four valve modes), or None if it may."""
    try:
        values = command.valve_modes if output == "valve" else command.brake_torque
        values = tuple(values)
    except (AttributeError, TypeError):
        return NOT_A_COMMAND
    if len(values) != WHEELS:
        return NOT_A_COMMAND
    if output == "valve":
        ok = all(isinstance(v, Integral) and not isinstance(v, bool) and v in MODES for v in values)
        return None if ok else BAD_VALVE_MODE
    if not all(isinstance(v, Real) and not isinstance(v, bool) for v in values):
        return NOT_A_COMMAND
    if not all(math.isfinite(v) for v in values):
        return NOT_FINITE
    if min(values) < 0.0:
        return NEGATIVE
    return ABOVE_LIMIT if max(values) > torque_limit_nm else None
