"""The compiler for the physics and the control laws: numba's nopython JIT, cached on disk.

The equations stay small pure functions of floats and tuples, one per quantity; compiled,
they run at native speed and call each other without Python's per-call cost. Python code
calls them as it would any function. ``NUMBA_DISABLE_JIT=1`` runs them as plain Python.
"""

from __future__ import annotations

from numba import njit

#: Decorator for a pure numeric function (physics, control law): compiled on first call, cached
#: beside its module.
compiled = njit(cache=True)
