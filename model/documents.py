"""Reading TOML and JSON documents, with unreadable or malformed files as :class:`FormatError`."""

from __future__ import annotations

import json
import os
import tomllib
from pathlib import Path
from typing import Any

from slam5g.model.fields import FormatError


def _unreadable(name: str, error: OSError) -> FormatError:
    return FormatError(name, "", "a file that cannot be read", f"a readable file ({error.strerror})")


def load_toml(path: str | Path) -> dict[str, Any]:
    """Parse a TOML file."""
    name = str(path)
    try:
        with open(path, "rb") as f:
            return tomllib.load(f)
    except OSError as e:
        raise _unreadable(name, e) from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
        raise FormatError(name, "", "malformed TOML", f"valid TOML ({e})") from None


def _reject_constant(name: str) -> float:
    raise ValueError(f"{name} is not a finite number")


def load_json(path: str | Path) -> Any:
    """Parse a JSON file; NaN and Infinity literals are rejected."""
    name = str(path)
    try:
        with open(path, encoding="utf-8") as f:
            return json.load(f, parse_constant=_reject_constant)
    except OSError as e:
        raise _unreadable(name, e) from None
    except (ValueError, RecursionError) as e:  # JSONDecodeError and UnicodeDecodeError are ValueErrors
        raise FormatError(name, "", "malformed JSON", f"valid JSON with finite numbers ({e})") from None


def write_atomic(path: str | Path, text: str) -> Path:
    """Write ``text`` to ``path`` atomically: a hidden temporary file beside it, renamed into
    place, so a reader (or a rerun after a crash) never sees a partial file."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    try:
        tmp.write_text(text, encoding="utf-8")
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return path


def load_document(path: str | Path) -> Any:
    """Parse a ``.json`` file as JSON and anything else as TOML."""
    return load_json(path) if str(path).lower().endswith(".json") else load_toml(path)
