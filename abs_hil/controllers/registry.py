"""Controllers by name, as python-can finds its interfaces: the built-in ones and installed
plug-ins register under the entry-point group ``abs_hil.controllers``; any other is named by
where it is, ``package.module:Class`` or ``path/to/file.py:Class``. A name that does not
load is one line (a ValueError), never a traceback.

A spec is what travels (to a sweep's workers, to the controller service a campaign starts):
a file's path in it is absolute, so that it names the same file from any directory.
"""

from __future__ import annotations

import hashlib
import importlib
import importlib.util
import inspect
import sys
from dataclasses import dataclass
from functools import cache
from importlib.metadata import EntryPoint, entry_points
from pathlib import Path

from abs_hil.controllers.base import Controller
from abs_hil.controllers.passthrough import NoAbs
from abs_hil.controllers.rule_based import RuleBased
from abs_hil.controllers.smc import SlidingMode, SlidingModeNdob

GROUP = "abs_hil.controllers"
#: The controllers abs-hil ships, as its own entry points name them (pyproject.toml).
BUILT_IN: dict[str, type[Controller]] = {cls.name: cls for cls in (SlidingMode, SlidingModeNdob, RuleBased, NoAbs)}
OWN_DISTRIBUTION = "abs-hil"


@dataclass(frozen=True)
class Available:
    """A controller that can be named: its name, where it comes from, and what it points at."""

    name: str
    source: str  # "built-in" or "installed (distribution version)"
    target: str  # module:Class


def _entry_points() -> dict[str, EntryPoint]:
    """The group's entry points by name; abs-hil's own first, so that a plug-in cannot take
    a built-in controller's name."""
    found: dict[str, EntryPoint] = {}
    for ep in sorted(entry_points(group=GROUP), key=lambda e: e.dist is None or e.dist.name != OWN_DISTRIBUTION):
        found.setdefault(ep.name, ep)
    return found


def available() -> list[Available]:
    """Every controller a name reaches: built-in and installed, with each one's source."""
    listed = {
        name: Available(name, "built-in", f"{cls.__module__}:{cls.__qualname__}") for name, cls in BUILT_IN.items()
    }
    for name, ep in _entry_points().items():
        dist = ep.dist
        own = dist is not None and dist.name == OWN_DISTRIBUTION
        source = "built-in" if own else f"installed ({dist.name} {dist.version})" if dist else "installed"
        listed[name] = Available(name, source, ep.value)
    return sorted(listed.values(), key=lambda a: (a.source != "built-in", a.name))


def normalise(spec: str, base: Path | None = None) -> str:
    """``spec`` as it travels: a file's path made absolute (relative to ``base``, the current
    directory by default); a name or a module unchanged."""
    where, sep, attr = spec.rpartition(":")
    if sep and _is_path(where):
        return f"{((base or Path.cwd()) / where).resolve()}:{attr}"
    return spec


def _is_path(where: str) -> bool:
    return where.endswith(".py") or "/" in where


@cache
def controller_class(spec: str) -> type[Controller]:
    """The controller class ``spec`` names: a registered name (built-in or installed),
    ``package.module:Class`` or ``path/to/file.py:Class``; a ValueError of one line says why
    one does not load."""
    where, sep, attr = spec.rpartition(":")
    if not sep:
        return _registered(spec)
    if not where or not attr:
        raise ValueError(f"{spec!r}: expected a controller's name, module:Class or file.py:Class")
    module = _load_file(where) if _is_path(where) else _load_module(where)
    cls = getattr(module, attr, None)
    if cls is None:
        raise ValueError(f"{spec}: {where} has no {attr!r}")
    return checked(cls, spec)


def _registered(name: str) -> type[Controller]:
    ep = _entry_points().get(name)
    if ep is None:
        if name in BUILT_IN:  # abs-hil run from a tree it was not installed from
            return BUILT_IN[name]
        known = ", ".join(a.name for a in available())
        raise ValueError(f"unknown controller {name!r}; choose one of {known}, or name module:Class or file.py:Class")
    try:
        cls = ep.load()
    except Exception as exc:
        raise ValueError(f"controller {name!r} ({ep.value}) failed to load: {type(exc).__name__}: {exc}") from None
    return checked(cls, name)


def _load_module(name: str) -> object:
    try:
        return importlib.import_module(name)
    except ModuleNotFoundError as exc:
        if exc.name and name.startswith(exc.name):
            raise ValueError(f"no module named {name!r}") from None
        raise ValueError(f"module {name!r} failed to import: ModuleNotFoundError: {exc}") from None
    except Exception as exc:
        raise ValueError(f"module {name!r} failed to import: {type(exc).__name__}: {exc}") from None


def _load_file(where: str) -> object:
    """The module a controller's file defines, loaded once under a name of its own (so that
    two files called ``controller.py`` do not meet, and pickles find it)."""
    path = Path(where).resolve()
    if not path.is_file():
        raise ValueError(f"no such file: {where}")
    name = f"abs_hil_plugin_{path.stem}_{hashlib.sha1(str(path).encode()).hexdigest()[:8]}"
    if name in sys.modules:
        return sys.modules[name]
    spec = importlib.util.spec_from_file_location(name, path)
    if spec is None or spec.loader is None:
        raise ValueError(f"{where}: not a Python file")
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    try:
        spec.loader.exec_module(module)
    except Exception as exc:
        del sys.modules[name]
        raise ValueError(f"{where} failed to import: {type(exc).__name__}: {exc}") from None
    return module


def checked(cls: object, spec: str) -> type[Controller]:
    """``cls`` if it is a controller the host can run, else the one line saying what it lacks."""
    if not inspect.isclass(cls) or not issubclass(cls, Controller):
        raise ValueError(f"{spec}: not a controller class (subclass abs_hil.api.Controller and define control())")
    if inspect.isabstract(cls):
        missing = ", ".join(sorted(cls.__abstractmethods__))
        raise ValueError(f"{spec}: {cls.__name__} does not define {missing}()")
    return cls


def label(spec: str) -> str:
    """A controller's short name for summaries, file names and tables: its ``name``, or its
    class's name for a plug-in that states none."""
    cls = controller_class(spec)
    return getattr(cls, "name", None) or cls.__name__
