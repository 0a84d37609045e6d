"""Validation of parsed file content, with errors that say where and what (docs/files.md §Common rules).

Readers parse a file into plain Python values (dicts, lists, numbers, strings) and walk them with
a :class:`Place`, which remembers the file and the position inside it.  Every check raises a
:class:`FormatError` naming the file, the place, the value found and what was expected.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, NoReturn

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]


class FormatError(ValueError):
    """A file (or an argument) does not have the expected content.

    Attributes
    ----------
    file : the file's name (or ``"argument"``).
    place : where inside it, e.g. ``"step 3, cluster 2, path 0, aoa_el"``.
    found : a short rendering of the value found.
    expected : what was expected, e.g. ``"a finite number"``.
    """

    def __init__(self, file: str, place: str, found: str, expected: str) -> None:
        self.file, self.place, self.found, self.expected = file, place, found, expected
        where = f"{file}: {place}" if place else file
        super().__init__(f"{where}: found {found}, expected {expected}")

    def __reduce__(self) -> tuple:  # raised in a worker process, re-raised in its parent
        return (type(self), (self.file, self.place, self.found, self.expected))


class UsageError(ValueError):
    """A bad argument, or inputs that cannot be used together (``--steps`` beyond the scenario,
    measurements of another time step, ``--backend smoother`` with ``--known-vehicle``): the
    user's to fix, reported in one line like a :class:`FormatError`."""


def render(value: Any, limit: int = 60) -> str:
    """A short, one-line rendering of a value for an error message."""
    if isinstance(value, _Missing):
        return "nothing"
    text = repr(value)
    text = " ".join(text.split())
    return text if len(text) <= limit else text[: limit - 3] + "..."


class _Missing:
    """Marker for a missing field."""


MISSING = _Missing()


@dataclass(frozen=True)
class Place:
    """A position inside a file: the file name and a trail of labels."""

    file: str
    trail: tuple[str, ...] = ()

    def at(self, label: str | int) -> Place:
        """The place one level further in (a field name, or a list index)."""
        if isinstance(label, int) and self.trail:
            return Place(self.file, (*self.trail[:-1], f"{self.trail[-1]}[{label}]"))
        return Place(self.file, (*self.trail, str(label)))

    def __str__(self) -> str:
        return ", ".join(self.trail)

    def fail(self, value: Any, expected: str) -> NoReturn:
        raise FormatError(self.file, str(self), render(value), expected)


def table(value: Any, place: Place, allowed: Iterable[str] | None = None) -> Mapping[str, Any]:
    """A mapping with string keys; with ``allowed``, unknown keys are an error (nothing is
    silently ignored)."""
    if not isinstance(value, Mapping):
        place.fail(value, "a table of fields")
    if allowed is not None:
        allowed = tuple(allowed)
        for key in value:
            if key not in allowed:
                place.at(str(key)).fail(key, f"no unknown field (known fields: {', '.join(allowed)})")
    return value


def entry(container: Mapping[str, Any], key: str, place: Place, default: Any = MISSING) -> Any:
    """``container[key]``, or ``default`` when given; a required field that is missing fails."""
    if key in container:
        return container[key]
    if isinstance(default, _Missing):
        place.at(key).fail(MISSING, "this required field")
    return default


def _as_float(value: Any, place: Place, expected: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        place.fail(value, expected)
    try:
        number = float(value)
    except OverflowError:
        place.fail(value, expected)
    if not math.isfinite(number):
        place.fail(value, expected)
    return number


def number(
    value: Any,
    place: Place,
    *,
    low: float = -math.inf,
    high: float = math.inf,
    low_open: bool = False,
    high_open: bool = False,
) -> float:
    """A finite number within [low, high] (open ends where asked)."""
    expected = "a finite number" + _range_text(low, high, low_open, high_open)
    x = _as_float(value, place, expected)
    if x < low or x > high or (low_open and x == low) or (high_open and x == high):
        place.fail(value, expected)
    return x


def _range_text(low: float, high: float, low_open: bool, high_open: bool) -> str:
    if low == -math.inf and high == math.inf:
        return ""
    if high == math.inf:
        return f" {'>' if low_open else '>='} {low:g}"
    if low == -math.inf:
        return f" {'<' if high_open else '<='} {high:g}"
    return f" in {'(' if low_open else '['}{low:g}, {high:g}{')' if high_open else ']'}"


def integer(value: Any, place: Place, *, low: int | None = None, high: int | None = None) -> int:
    """A whole number (an int, not a bool or a float) within [low, high]."""
    bounds = ""
    if low is not None and high is not None:
        bounds = f" in {low}..{high}"
    elif low is not None:
        bounds = f" >= {low}"
    expected = "a whole number" + bounds
    if isinstance(value, bool) or not isinstance(value, int):
        place.fail(value, expected)
    if (low is not None and value < low) or (high is not None and value > high):
        place.fail(value, expected)
    return int(value)


def boolean(value: Any, place: Place) -> bool:
    if not isinstance(value, bool):
        place.fail(value, "true or false")
    return value


def text(value: Any, place: Place, choices: Sequence[str] | None = None) -> str:
    """A non-empty string, one of ``choices`` when given."""
    if choices is not None:
        if not isinstance(value, str) or value not in choices:
            place.fail(value, "one of " + ", ".join(choices))
        return value
    if not isinstance(value, str) or not value:
        place.fail(value, "a non-empty string")
    return value


def sequence(value: Any, place: Place, *, length: int | None = None, min_length: int = 0) -> Sequence[Any]:
    """A list (not a string or a mapping) of the given length, or at least ``min_length``."""
    if isinstance(value, str | bytes | Mapping) or not isinstance(value, Sequence):
        place.fail(value, "a list" if length is None else f"a list of {length} items")
    if length is not None and len(value) != length:
        place.fail(value, f"a list of {length} items")
    if len(value) < min_length:
        place.fail(value, f"a list of at least {min_length} item{'s' if min_length != 1 else ''}")
    return value


def vector(
    value: Any,
    place: Place,
    length: int,
    *,
    low: float = -math.inf,
    names: Sequence[str] | None = None,
    low_open: bool = False,
) -> Array:
    """A list of ``length`` finite numbers (each >= low, or > low with ``low_open``)."""
    items = sequence(value, place, length=length)
    out = np.empty(length)
    for i, item in enumerate(items):
        where = place.at(names[i]) if names else place.at(i)
        out[i] = number(item, where, low=low, low_open=low_open)
    return out


def matrix(value: Any, place: Place, rows: int, cols: int, *, low: float = -math.inf) -> Array:
    """A list of ``rows`` lists of ``cols`` finite numbers."""
    items = sequence(value, place, length=rows)
    return np.array([vector(item, place.at(i), cols, low=low) for i, item in enumerate(items)]).reshape(
        rows, cols
    )


#: Relative tolerances of :func:`covariance`: asymmetry |P − Pᵀ| and a negative eigenvalue, both
#: against the largest |entry| (rounding in a writer's arithmetic, never a wrong sign).
COVARIANCE_RTOL = 1e-6


def covariance(value: Any, place: Place, n: int, largest: float = math.inf) -> Array:
    """An ``n`` × ``n`` covariance: finite, no entry larger than ``largest`` in magnitude,
    symmetric and positive semi-definite (to :data:`COVARIANCE_RTOL` of its largest entry).  An
    indefinite "covariance" would give a negative NEES and a negative Mahalanobis distance, so
    it is refused where it is read."""
    p = matrix(value, place, n, n)
    scale = float(np.abs(p).max(initial=0.0))
    if scale > largest:
        place.fail(value, f"a covariance with entries within ±{largest:g}")
    if np.abs(p - p.T).max(initial=0.0) > COVARIANCE_RTOL * scale:
        place.fail(value, "a symmetric covariance matrix")
    smallest = float(np.linalg.eigvalsh(0.5 * (p + p.T))[0])
    if smallest < -COVARIANCE_RTOL * scale:
        place.fail(value, f"a positive semi-definite covariance (its smallest eigenvalue is {smallest:.3g})")
    return p


def format_field(data: Any, place: Place, expected_format: str) -> None:
    """Check the top-level ``format`` field: a known version of the expected kind."""
    if not isinstance(data, Mapping):
        place.fail(data, "a table of fields at the top level")
    found = entry(data, "format", place)
    if found != expected_format:
        place.at("format").fail(found, f'"{expected_format}"')
