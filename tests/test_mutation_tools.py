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


def _module(name: str) -> object:
    found = importlib.util.spec_from_file_location(name, ROOT / "mutation" / f"{name}.py")
    module = importlib.util.module_from_spec(found)  # type: ignore[arg-type]
    found.loader.exec_module(module)  # type: ignore[union-attr]
    return module


def test_every_withheld_mutant_says_why() -> None:
    """A `# pragma: no mutate` line is an equivalent mutant the docs list: it needs its reason."""
    withheld = _module("score").equivalents()
    assert withheld and not [line for line in withheld if "NO REASON GIVEN" in line]


def test_every_safety_pattern_names_a_function_that_exists() -> None:
    """mutation/safety.txt names functions by mutmut's mangled names: a renamed function must
    not silently drop out of the score."""
    patterns = [x.strip() for x in (ROOT / "mutation" / "safety.txt").read_text().splitlines()]
    for pattern in (p for p in patterns if p and not p.startswith("#")):
        module, _, name = pattern.removesuffix("__mutmut_*").removesuffix("*").rpartition(".")
        source = (ROOT / (module.replace(".", "/") + ".py")).read_text()
        if name.startswith("x\u01c1"):  # a method (or every method: an empty name)
            owner, _, method = name.removeprefix("x\u01c1").partition("\u01c1")
            assert f"class {owner}" in source and (not method or f"def {method}(" in source), pattern
        else:
            assert f"def {name.removeprefix('x_')}(" in source, pattern
