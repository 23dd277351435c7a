"""No ABS: the driver's torque goes straight to the calipers, so the wheels lock."""

from __future__ import annotations

from abs_hil.controllers.base import BrakeCommand, Controller, Measurement


class NoAbs(Controller):
    """Base braking: the command is the driver's demand."""

    name = "none"

    def step(self, m: Measurement) -> BrakeCommand:
        return BrakeCommand(m.driver_torque)
