"""A small TOML writer for the documents slam5g writes (scenarios, likelihood tables).

It writes scalars and arrays inline, tables as ``[a.b]`` headers and lists of tables as
``[[name]]``, which keeps hand-editable files readable.  Only finite numbers, booleans, strings,
arrays of those and nested tables are supported; anything else raises ``TypeError``.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from typing import Any


def _value(x: Any) -> str:
    if isinstance(x, bool):
        return "true" if x else "false"
    if isinstance(x, int):
        return str(x)
    if isinstance(x, float):
        if not math.isfinite(x):
            raise TypeError(f"TOML writer: {x} is not a finite number")
        return repr(x)
    if isinstance(x, str):
        return json.dumps(x, ensure_ascii=False)
    if isinstance(x, Sequence):
        return "[" + ", ".join(_value(v) for v in x) + "]"
    raise TypeError(f"TOML writer: cannot write {type(x).__name__} {x!r}")


def _is_table_list(x: Any) -> bool:
    return (
        isinstance(x, Sequence)
        and not isinstance(x, str)
        and bool(x)
        and all(isinstance(v, Mapping) for v in x)
    )


def _key(k: str) -> str:
    return k if k and all(c.isalnum() or c in "_-" for c in k) else json.dumps(k)


def _table(doc: Mapping[str, Any], prefix: str, out: list[str]) -> None:
    for k, v in doc.items():
        if not isinstance(v, Mapping) and not _is_table_list(v):
            out.append(f"{_key(k)} = {_value(v)}")
    for k, v in doc.items():
        name = f"{prefix}{_key(k)}"
        if isinstance(v, Mapping):
            out.append(f"\n[{name}]")
            _table(v, f"{name}.", out)
        elif _is_table_list(v):
            for item in v:
                out.append(f"\n[[{name}]]")
                _table(item, f"{name}.", out)


def dumps(doc: Mapping[str, Any]) -> str:
    """The TOML text of a document."""
    out: list[str] = []
    _table(doc, "", out)
    return "\n".join(out) + "\n"
