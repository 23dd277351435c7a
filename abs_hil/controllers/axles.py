"""Coordinating the two wheels of an axle on split mu, where individual control would brake
the high-mu side harder and yaw the car towards it.

- *select-low* (rear axle, an option): both rear wheels get the lower demand.
- *yaw moment limitation* on the front axle (the Giermomentaufbauverzoegerung of production
  ABS): the high-mu front wheel's torque may exceed the low-mu one's only by an allowance
  that grows with time since brake onset, so the driver has time to counter-steer.

The *degraded mode*, while a wheel sensor is lost or a wheel reads 0 while released (a
sensor dropping out looks like that before it is found out): the blind wheel takes its
axle partner's command, and braked at its partner's peak it could lock unseen; and a car
whose front wheels brake below their peak while the rears sit at theirs oversteers into a
spin (the fronts keep their side force, the rears lose theirs). So both axles then run
select-low (no front allowance: a yaw moment the driver would have to hold for the whole
stop) at ``DEGRADED_SLIP_SHARE`` of their reference slip: the fronts below the peak, so
that the blind wheel at its partner's torque keeps a margin to it, the rears further
below, where the tyre keeps most of its side force.
"""

from __future__ import annotations

import numpy as np

from abs_hil.controllers.base import ControllerConfig
from abs_hil.core.compiled import compiled

#: In the degraded mode, the wheels run at this share of their reference slip (front, rear).
DEGRADED_SLIP_SHARE = (0.7, 0.5)


def front_allowance_nm(t_s: float, config: ControllerConfig) -> float:
    """How much more torque [N m] one front wheel may have than the other, t_s into the stop."""
    return config.yaw_diff_start_nm + config.yaw_diff_rate_nm_per_s * t_s


@compiled
def coordinate_axle_torques(torque_nm: np.ndarray, allowance_nm: float, yaw_limit: bool, select_low: bool) -> None:
    """The torques, in place, with the front difference limited to the allowance and, if
    chosen, select-low at the rear."""
    if yaw_limit:
        cap = min(torque_nm[0], torque_nm[1]) + allowance_nm
        torque_nm[0], torque_nm[1] = min(torque_nm[0], cap), min(torque_nm[1], cap)
    if select_low:
        torque_nm[2] = torque_nm[3] = min(torque_nm[2], torque_nm[3])
