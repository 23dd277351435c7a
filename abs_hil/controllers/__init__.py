"""ABS controllers behind one interface, chosen by name."""

from __future__ import annotations

import dataclasses

from abs_hil.controllers.base import BrakeCommand, Controller, ControllerConfig, Measurement
from abs_hil.controllers.passthrough import NoAbs
from abs_hil.controllers.rule_based import RuleBased
from abs_hil.controllers.smc import SlidingMode, SlidingModeNdob
from abs_hil.controllers.valves import ValveOutput

CONTROLLERS: dict[str, type[Controller]] = {cls.name: cls for cls in (SlidingMode, SlidingModeNdob, RuleBased, NoAbs)}
#: Controllers that command valves themselves (the others through a ValveOutput).
VALVE_NATIVE = frozenset({"rule-based"})
OUTPUTS = ("torque", "valve")


def gains_for(name: str, gains: tuple[float, float]) -> tuple[float, float] | None:
    """The gains a controller runs with, as reported: None for one that has none."""
    return gains if CONTROLLERS[name].uses_gains else None


def gains_label(gains: list[float] | tuple[float, ...] | None) -> str:
    """`` (K 17/12 1/s)`` for a summary's gains, nothing for a controller without gains."""
    return f" (K {gains[0]:g}/{gains[1]:g} 1/s)" if gains else ""


def make_controller(name: str, config: ControllerConfig, output: str = "torque") -> Controller:
    """The controller called ``name`` (see ``CONTROLLERS``); ``output="valve"`` makes a
    torque controller command valves through its own pressure estimate (its law with the
    boundary layer valves need, ``ControllerConfig.smc_boundary_layer``)."""
    try:
        cls = CONTROLLERS[name]
    except KeyError:
        raise ValueError(f"unknown controller {name!r}; choose one of {', '.join(CONTROLLERS)}") from None
    if output not in OUTPUTS:
        raise ValueError(f"unknown output {output!r}; choose torque or valve")
    if output == "valve" and name not in VALVE_NATIVE:
        law = dataclasses.replace(config, boundary_layer=config.smc_boundary_layer(valves=True))
        return ValveOutput(cls(law), config)
    return cls(config)


__all__ = [
    "CONTROLLERS",
    "OUTPUTS",
    "VALVE_NATIVE",
    "BrakeCommand",
    "Controller",
    "ControllerConfig",
    "Measurement",
    "gains_for",
    "gains_label",
    "make_controller",
]
