"""Coordinating the two wheels of an axle on split mu, where individual control would brake
the high-mu side harder and yaw the car towards it.

- *select-low* (rear axle, an option): both rear wheels get the lower demand.
- *yaw moment limitation* on the front axle (the Giermomentaufbauverzoegerung of production
  ABS): the high-mu front wheel's torque may exceed the low-mu one's only by an allowance
  that grows with time since brake onset, so the driver has time to counter-steer.
"""

from __future__ import annotations

from abs_hil.controllers.base import ControllerConfig


def front_allowance_nm(t_s: float, config: ControllerConfig) -> float:
    """How much more torque [N m] one front wheel may have than the other, t_s into the stop."""
    return config.yaw_diff_start_nm + config.yaw_diff_rate_nm_per_s * t_s


def coordinate_axles(torque: list[float], t_s: float, config: ControllerConfig) -> list[float]:
    """The torques with the front difference limited and, if chosen, select-low at the rear."""
    out = list(torque)
    if config.yaw_moment_limit:
        cap = min(out[0], out[1]) + front_allowance_nm(t_s, config)
        out[0], out[1] = min(out[0], cap), min(out[1], cap)
    if config.select_low_rear:
        out[2] = out[3] = min(out[2], out[3])
    return out
