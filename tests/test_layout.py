"""The kernels' parameter arrays are laid out by name: one layout per array."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import pytest

from abs_hil.core.layout import offsets, pack, size


class Example(NamedTuple):
    gain: int = 4
    deadband: int = 1
    period: int = 1


def test_offsets_follow_the_fields_and_their_widths() -> None:
    at = offsets(Example)
    assert (at.gain, at.deadband, at.period) == (0, 4, 5) and size(Example) == 6


def test_pack_puts_each_value_in_its_named_slot_and_refuses_a_missing_or_unknown_one() -> None:
    array = pack(Example, period=0.001, gain=(1.0, 2.0, 3.0, 4.0), deadband=3.0)
    assert np.array_equal(array, [1.0, 2.0, 3.0, 4.0, 3.0, 0.001])
    with pytest.raises(ValueError, match="missing"):
        pack(Example, gain=(1.0,) * 4, deadband=3.0)
    with pytest.raises(ValueError, match="unknown"):
        pack(Example, gain=(1.0,) * 4, deadband=3.0, period=0.001, gian=1.0)
