"""A controller's own parameters: a frozen dataclass of numbers with their defaults, which a
YAML file (``--algo-params``) overrides key by key. A field's metadata may state its
``unit`` and its ``range=(low, high)``: the interval ``tune`` searches it over."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Any

import yaml


def parameter(default: float, low: float, high: float, unit: str = "") -> Any:
    """A field of a controller's ``Params``: its default, the interval ``tune`` searches it
    over, and its unit."""
    return dataclasses.field(default=default, metadata={"range": (low, high), "unit": unit})


def load_params(params: type, path: str | Path | None = None, values: tuple[tuple[str, float], ...] = ()) -> Any:
    """``params``'s defaults, with what the YAML at ``path`` sets and then ``values`` (a
    search's, or ``--param``'s); a file that cannot be read, a key the controller does not
    have or a value that is not a finite number is a one-line ValueError."""
    raw: dict[str, object] = {}
    if path is not None:
        path = Path(path)
        try:
            raw = yaml.safe_load(path.read_text(encoding="utf-8")) or {}
        except (OSError, UnicodeDecodeError, yaml.YAMLError) as exc:
            raise ValueError(f"{path}: cannot read the controller's parameters: {type(exc).__name__}") from None
        if not isinstance(raw, dict):
            raise ValueError(f"{path}: expected a mapping of parameters")
        with_values(params, raw, str(path))
    with_values(params, dict(values), "--param")
    return with_values(params, {**raw, **dict(values)}, str(path or "--param"))


def with_values(params: type, values: dict[str, object], where: str = "parameters") -> Any:
    """``params`` with ``values`` over its defaults, each key and value checked."""
    known = {f.name for f in dataclasses.fields(params)}
    for key, value in values.items():
        if key not in known:
            raise ValueError(f"{where}: {key}: unknown key (expected one of: {', '.join(sorted(known))})")
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise ValueError(f"{where}: {key}: expected a finite number")
    return params(**{k: float(v) for k, v in values.items()})  # type: ignore[arg-type]


def tunable(params: type | None) -> dict[str, tuple[float, float]]:
    """The parameters a search may vary, with their ranges (those whose metadata states one)."""
    if params is None:
        return {}
    return {f.name: tuple(f.metadata["range"]) for f in dataclasses.fields(params) if "range" in f.metadata}
