"""Reading TOML and JSON documents, with unreadable or malformed files as :class:`FormatError`."""

from __future__ import annotations

import json
import os
import stat
import tomllib
from pathlib import Path
from typing import Any

from slam5g.model.fields import FormatError

#: The largest document read [B]: a measurement file of 40 steps of a physical-layer run is a few MB.
MAX_FILE_BYTES = 1 << 30
_BOM = "\ufeff"


def _unreadable(name: str, error: OSError) -> FormatError:
    return FormatError(name, "", "a file that cannot be read", f"a readable file ({error.strerror})")


def _read_text(path: str | Path) -> str:
    """The text of a regular file of at most MAX_FILE_BYTES, UTF-8 (a leading byte-order mark
    is dropped).  A FIFO, a device or a folder is refused before it is opened, so that reading
    never blocks."""
    name = str(path)
    try:
        info = os.stat(path)
        if not stat.S_ISREG(info.st_mode):
            kind = (
                "a folder"
                if stat.S_ISDIR(info.st_mode)
                else "a FIFO"
                if stat.S_ISFIFO(info.st_mode)
                else "not a regular file"
            )
            raise FormatError(name, "", kind, "a regular file")
        if info.st_size > MAX_FILE_BYTES:
            raise FormatError(name, "", f"{info.st_size} bytes", f"a file of at most {MAX_FILE_BYTES} bytes")
        with open(path, "rb") as f:
            data = f.read(MAX_FILE_BYTES + 1)
    except OSError as e:
        raise _unreadable(name, e) from None
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as e:
        raise FormatError(
            name, "", f"the byte {data[e.start]:#04x} at offset {e.start}", "UTF-8 text"
        ) from None
    return text[1:] if text.startswith(_BOM) else text


def load_toml(path: str | Path) -> dict[str, Any]:
    """Parse a TOML file (UTF-8, an optional byte-order mark)."""
    text = _read_text(path)
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise FormatError(str(path), "", "malformed TOML", f"valid TOML ({e})") from None


def _reject_constant(name: str) -> float:
    raise ValueError(f"{name} is not a finite number")


def _unique_keys(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in pairs:
        if key in out:
            raise ValueError(f"the key {key!r} is given twice in one object")
        out[key] = value
    return out


def load_json(path: str | Path) -> Any:
    """Parse a JSON file (UTF-8, an optional byte-order mark); NaN and Infinity literals and
    keys given twice in one object are rejected."""
    text = _read_text(path)
    try:
        return json.loads(text, parse_constant=_reject_constant, object_pairs_hook=_unique_keys)
    except RecursionError:
        raise FormatError(str(path), "", "JSON nested too deeply", "valid JSON of a slam5g format") from None
    except ValueError as e:  # JSONDecodeError is a ValueError
        raise FormatError(str(path), "", "malformed JSON", f"valid JSON with finite numbers ({e})") from None


def write_atomic(path: str | Path, text: str) -> Path:
    """Write ``text`` to ``path`` atomically: a hidden temporary file beside it, renamed into
    place, so a reader (or a rerun after a crash) never sees a partial file.  An error names
    ``path``, never the temporary file."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    try:
        tmp.write_text(text, encoding="utf-8")
        os.replace(tmp, path)
    except OSError as e:
        raise OSError(e.errno, e.strerror, str(path)) from None
    finally:
        tmp.unlink(missing_ok=True)
    return path


def load_document(path: str | Path) -> Any:
    """Parse a ``.json`` file as JSON and anything else as TOML."""
    return load_json(path) if str(path).lower().endswith(".json") else load_toml(path)
