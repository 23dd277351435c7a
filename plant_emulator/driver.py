"""The driver's steering: fixed, or a heading-holding driver (as on a split-mu test track,
where the driver keeps the car straight while the brake's yaw moment pulls it aside).

The heading-holding driver is a PD law on the heading error with a first-order lag for
the driver's and the steering's response, and a limit on the road-wheel angle.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class DriverParams:
    """Steering of the driver model. Gains act on the road-wheel angle."""

    steering: str = "fixed"  # or "heading_hold"
    steer_deg: float = 0.0  # fixed: the road-wheel angle
    heading_gain: float = 1.5  # heading_hold: rad of steer per rad of heading error
    yaw_rate_gain: float = 0.3  # heading_hold: rad of steer per rad/s of yaw rate (damping)
    max_steer_deg: float = 6.0  # heading_hold: about 100 deg at the steering wheel (ratio 16)
    steer_lag_s: float = 0.15  # heading_hold: driver and steering response


STEERING = ("fixed", "heading_hold")


def heading_hold_target(psi_rad: float, yaw_rate_rps: float, params: DriverParams) -> float:
    """The road-wheel angle [rad] the driver aims at to bring the heading back to 0."""
    limit = math.radians(params.max_steer_deg)
    target = -(params.heading_gain * psi_rad + params.yaw_rate_gain * yaw_rate_rps)
    return min(max(target, -limit), limit)


class Driver:
    """Steering state of one stop; ``steer`` is called once per control period."""

    def __init__(self, params: DriverParams) -> None:
        self.params = params
        self.angle_rad = math.radians(params.steer_deg)

    def steer(self, psi_rad: float, yaw_rate_rps: float, dt_s: float) -> float:
        """The road-wheel angle [rad] for the next ``dt_s``."""
        p = self.params
        if p.steering == "heading_hold":
            target = heading_hold_target(psi_rad, yaw_rate_rps, p)
            self.angle_rad += (target - self.angle_rad) * -math.expm1(-dt_s / p.steer_lag_s)
        return self.angle_rad
