"""The compiler for the physics and the control laws: numba's nopython JIT, cached on disk.

The equations stay small pure functions of floats and tuples, one per quantity; compiled,
they run at native speed and call each other without Python's per-call cost. Python code
calls them as it would any function. With numba's own switch ``NUMBA_DISABLE_JIT=1`` they
run as plain Python and numba is not even imported (importing it took up to 10 s on
vcan-vm's one CPU).
"""

from __future__ import annotations

import os
from collections.abc import Callable
from typing import TypeVar

F = TypeVar("F", bound=Callable)

if os.environ.get("NUMBA_DISABLE_JIT", "0") not in ("", "0"):

    def compiled(fn: F) -> F:
        """Plain Python: the function as written."""
        return fn

else:
    from numba import njit

    #: Decorator for a pure numeric function (physics, control law): compiled on first call,
    #: cached beside its module.
    compiled = njit(cache=True)
