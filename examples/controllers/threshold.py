"""A bang-bang ABS on wheel slip, the shortest controller worth writing: per wheel, release
the brake to a fraction of the driver's torque once the slip passes ``slip_release``, give
the driver's torque back once it falls under ``slip_apply`` (hysteresis keeps it from
switching every cycle). A template: copy it, and change ``control``.

    abs-hil simulate --algo examples/controllers/threshold.py:Threshold
"""

from __future__ import annotations

from dataclasses import dataclass

from abs_hil.api import BrakeCommand, Controller, Measurement, VehicleEstimate, parameter, wheel_slip


class Threshold(Controller):
    """Release above one slip, apply below another."""

    name = "threshold"

    @dataclass(frozen=True)
    class Params:
        slip_release: float = parameter(0.14, 0.05, 0.30)  # release above this slip [-]
        slip_apply: float = parameter(0.06, 0.01, 0.20)  # re-apply below this slip [-]
        release_fraction: float = parameter(0.0, 0.0, 0.9)  # of the driver's torque, while released [-]

    def restart(self) -> None:
        self.released = [False] * 4

    def control(self, m: Measurement, estimate: VehicleEstimate, caps: tuple[float, ...]) -> BrakeCommand:
        p, omega_v = self.params, estimate.v_ref / self.config.r_eff_m
        torque = []
        for i in range(4):
            slip = -wheel_slip(estimate.omega[i], omega_v)  # positive when braking
            if slip > p.slip_release:
                self.released[i] = True
            elif slip < p.slip_apply:
                self.released[i] = False
            demand = m.driver_torque[i] * (p.release_fraction if self.released[i] else 1.0)
            torque.append(min(demand, caps[i]))
        return BrakeCommand(tuple(torque))
