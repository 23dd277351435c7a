"""Named layouts for the flat float arrays the compiled kernels take (numba passes an array in
nanoseconds, a NamedTuple of many fields in microseconds). A layout is a NamedTuple class whose
fields name the slots and whose defaults give each slot's width (1, or 4 for a value per wheel);
``offsets`` turns it into an instance of the same class holding each slot's first index, which a
kernel reads as a compile-time constant (``params[SMC.r_eff]``). Each array has one layout, so
no two modules can read different slots under one name."""

from __future__ import annotations

from typing import Any, NamedTuple, TypeVar

import numpy as np

L = TypeVar("L", bound=NamedTuple)


def offsets(layout: type[L]) -> L:
    """Each slot's first index in the array, in field order."""
    out, index = {}, 0
    for name in layout._fields:
        out[name] = index
        index += layout._field_defaults.get(name, 1)
    return layout(**out)


def size(layout: type[NamedTuple]) -> int:
    """The array's length."""
    return sum(layout._field_defaults.get(name, 1) for name in layout._fields)


def pack(layout: type[NamedTuple], **values: Any) -> np.ndarray:
    """The array holding ``values`` by slot name: every slot given, each with its width."""
    missing = set(layout._fields) - set(values)
    unknown = set(values) - set(layout._fields)
    if missing or unknown:
        raise ValueError(f"{layout.__name__}: missing {sorted(missing)}, unknown {sorted(unknown)}")
    out = np.empty(size(layout))
    at = offsets(layout)
    for name in layout._fields:
        width = layout._field_defaults.get(name, 1)
        out[getattr(at, name) : getattr(at, name) + width] = values[name]
    return out
