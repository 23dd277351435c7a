"""No ABS: the driver's torque goes straight to the calipers, so the wheels lock."""

from __future__ import annotations

from abs_hil.contract.messages import VehicleEstimate
from abs_hil.controllers.base import BrakeCommand, Controller, Measurement


class NoAbs(Controller):
    """Base braking: the command is the driver's demand (the estimator still runs: what it
    makes of four locked wheels is part of the comparison)."""

    name = "none"

    def control(self, m: Measurement, estimate: VehicleEstimate, caps: tuple[float, ...]) -> BrakeCommand:
        return BrakeCommand(m.driver_torque)
