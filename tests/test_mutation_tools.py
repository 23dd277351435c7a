"""The mutation-testing helpers (mutation/, docs/mutation.md): which mutants a change selects."""

from __future__ import annotations

import importlib.util
import inspect
from pathlib import Path

from abs_hil.contract import codec
from abs_hil.core import kpi

ROOT = Path(__file__).resolve().parents[1]
spec = importlib.util.spec_from_file_location("changed", ROOT / "mutation" / "changed.py")
changed = importlib.util.module_from_spec(spec)  # type: ignore[arg-type]
spec.loader.exec_module(changed)  # type: ignore[union-attr]


def test_a_changed_line_selects_the_mutants_of_its_method_or_function() -> None:
    _, decode_at = inspect.getsourcelines(codec.Codec.decode)
    _, kpi_at = inspect.getsourcelines(kpi.compute_kpis)
    assert changed.patterns("abs_hil/contract/codec.py", {decode_at + 3}) == [
        "abs_hil.contract.codec.x\u01c1Codec\u01c1decode__mutmut_*"
    ]
    assert changed.patterns("abs_hil/core/kpi.py", {kpi_at + 1}) == ["abs_hil.core.kpi.x_compute_kpis__mutmut_*"]


def test_lines_outside_any_function_select_nothing() -> None:
    assert changed.patterns("abs_hil/contract/codec.py", {1, 2}) == []  # the module docstring
