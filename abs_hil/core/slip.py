"""Longitudinal slip (eq. 1, 7): the one slip function, for the plant, the controllers and the
log readers alike (see docs/physics.md for the sign and the denominator)."""

from __future__ import annotations

from abs_hil.core.compiled import compiled

#: The slip's denominator never falls below this [rad/s] (0.035 m/s at the wheel): a wheel sliding
#: straight sideways has no forward speed to divide by. Stops end at 1 km/h (0.8 rad/s) or more.
OMEGA_V_MIN = 0.1


@compiled
def slip_scale(omega_v: float) -> float:
    """The slip's denominator |omega_v| [rad/s]: with the magnitude, a wheel that travels
    backwards (a car that spun) has positive slip when locked, so its force opposes its
    motion, as a sliding tyre's does."""
    return max(abs(omega_v), OMEGA_V_MIN)


@compiled
def wheel_slip(omega: float, omega_v: float) -> float:
    """Slip lam = (omega - omega_v) / |omega_v| [-] of a wheel at omega [rad/s] whose centre moves
    at omega_v [rad/s] (eq. 1, 7): negative when braking, -1 locked while rolling forwards."""
    return (omega - omega_v) / slip_scale(omega_v)
