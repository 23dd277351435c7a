"""The compiler for the physics and the control laws: numba's nopython JIT, cached on disk.

The equations stay small pure functions of floats and tuples, one per quantity; compiled,
they run at native speed and call each other without Python's per-call cost. Python code
calls them as it would any function. With numba's own switch ``NUMBA_DISABLE_JIT=1`` they
run as plain Python and numba is not even imported (importing it took up to 10 s on
vcan-vm's one CPU).

numba's cache notices a change to a function's own file only, not to a function it calls
in another file, nor to a module constant it read (its documented limits): after an edit
of ``valves.dump_priority`` the rule-based logic that calls it would run the old code from
the cache. So the cache lives in a directory of its own per version of the sources (a
digest of every module of ``abs_hil`` and ``plant_emulator``), under the user's cache
directory; ``NUMBA_CACHE_DIR`` set by the user wins.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import TypeVar

F = TypeVar("F", bound=Callable)

#: Caches of other source versions unused this long are removed [s].
STALE_CACHE_S = 7 * 24 * 3600.0


def source_digest(root: Path | None = None) -> str:
    """A digest of the sources of both packages (under ``root``, default this checkout or
    installation): any edit gives another."""
    root = root or Path(__file__).resolve().parents[2]
    h = hashlib.blake2b(digest_size=8)
    for package in ("abs_hil", "plant_emulator"):
        for path in sorted((root / package).rglob("*.py")):
            h.update(str(path.relative_to(root)).encode())
            h.update(path.read_bytes())
    return h.hexdigest()


def cache_dir() -> Path | None:
    """This source version's cache directory (made, and stale siblings removed), or None
    where none can be made (numba then caches beside the modules, as by default)."""
    base = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "abs-hil" / "numba"
    try:
        here = base / source_digest()
        here.mkdir(parents=True, exist_ok=True)
        os.utime(here)
    except OSError:
        return None
    for other in base.iterdir():
        try:
            if other != here and time.time() - other.stat().st_mtime > STALE_CACHE_S:
                shutil.rmtree(other, ignore_errors=True)
        except OSError:
            pass
    return here


if os.environ.get("NUMBA_DISABLE_JIT", "0") not in ("", "0"):

    def compiled(fn: F) -> F:
        """Plain Python: the function as written."""
        return fn

else:
    if not os.environ.get("NUMBA_CACHE_DIR") and (where := cache_dir()) is not None:
        os.environ["NUMBA_CACHE_DIR"] = str(where)
        if "numba" in sys.modules:  # imported before us: it has read its configuration already
            from numba.core import config

            config.reload_config()
    from numba import njit

    #: Decorator for a pure numeric function (physics, control law): compiled on first call,
    #: cached per source version.
    compiled = njit(cache=True)
