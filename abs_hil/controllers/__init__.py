"""ABS controllers behind one interface, chosen by name."""

from __future__ import annotations

from abs_hil.controllers.base import BrakeCommand, Controller, ControllerConfig, Measurement
from abs_hil.controllers.passthrough import NoAbs
from abs_hil.controllers.smc import SlidingMode, SlidingModeNdob

CONTROLLERS: dict[str, type[Controller]] = {cls.name: cls for cls in (SlidingMode, SlidingModeNdob, NoAbs)}


def make_controller(name: str, config: ControllerConfig) -> Controller:
    """The controller called ``name`` (see ``CONTROLLERS``)."""
    try:
        return CONTROLLERS[name](config)
    except KeyError:
        raise ValueError(f"unknown controller {name!r}; choose one of {', '.join(CONTROLLERS)}") from None


__all__ = ["CONTROLLERS", "BrakeCommand", "Controller", "ControllerConfig", "Measurement", "make_controller"]
