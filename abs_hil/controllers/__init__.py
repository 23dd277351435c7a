"""ABS controllers behind one interface, found by name (registry.py): the built-in ones and
any the user brings."""

from __future__ import annotations

import dataclasses

from abs_hil.controllers.base import BrakeCommand, Controller, ControllerConfig, Measurement
from abs_hil.controllers.guard import failure
from abs_hil.controllers.registry import BUILT_IN, available, controller_class, label, normalise
from abs_hil.controllers.valves import ValveOutput

#: The built-in controllers by name (the registry finds them, and installed ones, by entry point).
CONTROLLERS = BUILT_IN
OUTPUTS = ("torque", "valve")
#: Why a torque output cannot drive the hydraulic actuator (each command adds what to use).
TORQUE_ON_HYDRAULIC = "the hydraulic actuator is driven by valve modes"


def torque_on_hydraulic(actuator: str, output: str | None, name: str) -> bool:
    """A torque output asked of the hydraulic actuator, of a controller that does not command
    valves itself: refused, as the modulator takes valve modes only."""
    return actuator == "hydraulic" and output == "torque" and not controller_class(name).commands_valves


def gains_for(name: str, gains: tuple[float, float]) -> tuple[float, float] | None:
    """The gains a controller runs with, as reported: None for one that has none."""
    return gains if controller_class(name).uses_gains else None


def gains_label(gains: list[float] | tuple[float, ...] | None) -> str:
    """`` (K 17/12 1/s)`` for a summary's gains, nothing for a controller without gains."""
    return f" (K {gains[0]:g}/{gains[1]:g} 1/s)" if gains else ""


def params_of(controller: Controller) -> dict[str, float] | None:
    """The parameters a controller runs with, as a summary reports them; None for one that
    takes none."""
    return None if controller.params is None else dataclasses.asdict(controller.params)


def make_controller(name: str, config: ControllerConfig, output: str = "torque") -> Controller:
    """The controller ``name`` names (a registered name, module:Class or file.py:Class, see
    registry.py); ``output="valve"`` makes a torque controller command valves through its own
    pressure estimate (its law with the boundary layer valves need,
    ``ControllerConfig.smc_boundary_layer``)."""
    cls = controller_class(name)
    if output not in OUTPUTS:
        raise ValueError(f"unknown output {output!r}; choose torque or valve")
    try:
        if output == "valve" and not cls.commands_valves:
            law = dataclasses.replace(config, boundary_layer=config.smc_boundary_layer(valves=True))
            return ValveOutput(cls(law), config)
        return cls(config)
    except Exception as exc:
        raise failure(cls, "__init__", exc) from exc


__all__ = [
    "CONTROLLERS",
    "OUTPUTS",
    "TORQUE_ON_HYDRAULIC",
    "BrakeCommand",
    "Controller",
    "ControllerConfig",
    "Measurement",
    "available",
    "controller_class",
    "gains_for",
    "gains_label",
    "label",
    "make_controller",
    "normalise",
    "params_of",
    "torque_on_hydraulic",
]
