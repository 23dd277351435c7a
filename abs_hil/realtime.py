"""What a real-time Python loop needs: no cyclic GC pauses inside the loop."""

from __future__ import annotations

import gc
from collections.abc import Iterator
from contextlib import contextmanager


@contextmanager
def no_gc_pauses() -> Iterator[None]:
    """Disable the cyclic garbage collector for the loop (refcounting still frees the
    loop's acyclic garbage), collect once before and after."""
    was_enabled = gc.isenabled()
    gc.collect()
    gc.disable()
    try:
        yield
    finally:
        if was_enabled:
            gc.enable()
        gc.collect()
