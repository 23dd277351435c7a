"""A node's settings as its command line. Each config field a node's process needs names its
flag in the field's metadata (``{"flag": "--rate"}``; ``"none"``: how None is written), so a
child process's arguments come from the very config objects the thread path runs on, and
no option is lost on the way.

Values are written so that the command line reads them back exactly: floats by ``repr``,
pairs as ``a,b``, ``(key, value)`` pairs as the flag once each, ``--param k=v``
(``"repeat": True``), a ``bool`` as the bare flag when true, ``None`` as the metadata's
``"none"`` text (``--max-command-age none``) or left out (the child's default)."""

from __future__ import annotations

import dataclasses
from typing import Any


def _text(value: Any) -> str:
    if isinstance(value, float):
        return repr(value)
    if isinstance(value, tuple):
        return ",".join(_text(v) for v in value)
    return str(value)


def node_args(cfg: Any) -> list[str]:
    """The command-line arguments that reproduce ``cfg`` (a dataclass) in a child process; a
    nested config without a flag of its own contributes its fields."""
    out: list[str] = []
    for f in dataclasses.fields(cfg):
        value = getattr(cfg, f.name)
        name = f.metadata.get("flag")
        if name is None:
            if dataclasses.is_dataclass(value) and not isinstance(value, type):
                out += node_args(value)
            continue
        if f.metadata.get("repeat"):  # (key, value) pairs: the flag once per pair
            out += [arg for key, item in value for arg in (name, f"{key}={_text(item)}")]
        elif isinstance(value, bool):
            out += [name] if value else []
        elif value is None:
            none = f.metadata.get("none")
            out += [name, none] if none is not None else []
        else:
            out += [name, _text(value)]
    return out
