"""Likelihood tables in files: ``[likelihood.TYPE]`` overrides of Table I (docs/likelihood.md §Likelihood
table file).

The same tables appear in a scenario and in a standalone ``slam5g-likelihood/1`` file::

    format = "slam5g-likelihood/1"
    [likelihood.MR]
    min_paths = 2
    geometric_p = 0.55
    first_path_bias = [0.07, 0.0, 0.0, 0.0, 0.0]
    first_path_std = [0.1, 0.008, 0.008, 0.008, 0.008]
    diffuse_mean = 0.435
    diffuse_std = 0.3

A table may give only some fields of a row; the others keep Table I's values.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from slam5g.model.channel import CHANNEL_FIELDS
from slam5g.model.documents import load_toml
from slam5g.model.environment import LANDMARK_TYPES
from slam5g.model.fields import Place, format_field, integer, number, table, vector
from slam5g.model.likelihood import TABLE_I, LikelihoodModel, TypeLikelihood

LIKELIHOOD_FORMAT = "slam5g-likelihood/1"
ROW_FIELDS = ("min_paths", "geometric_p", "first_path_bias", "first_path_std", "diffuse_mean", "diffuse_std")
_DIFFUSE_FIELDS = ("diffuse_mean", "diffuse_std")


def parse_row(value: Any, place: Place, landmark_type: str, base: TypeLikelihood) -> TypeLikelihood:
    """One ``[likelihood.TYPE]`` table merged over ``base``, validated."""
    data = table(value, place, ROW_FIELDS)
    merged: dict[str, Any] = {
        "min_paths": base.min_paths,
        "geometric_p": base.geometric_p,
        "first_path_bias": base.first_path_bias,
        "first_path_std": base.first_path_std,
        "diffuse_mean": base.diffuse_mean,
        "diffuse_std": base.diffuse_std,
    }
    if "min_paths" in data:
        merged["min_paths"] = integer(data["min_paths"], place.at("min_paths"), low=1)
    if "geometric_p" in data:
        merged["geometric_p"] = number(
            data["geometric_p"], place.at("geometric_p"), low=0, high=1, low_open=True
        )
    if "first_path_bias" in data:
        bias = vector(data["first_path_bias"], place.at("first_path_bias"), 5, names=CHANNEL_FIELDS)
        merged["first_path_bias"] = tuple(float(x) for x in bias)
    if "first_path_std" in data:
        std = vector(
            data["first_path_std"], place.at("first_path_std"), 5, low=0, low_open=True, names=CHANNEL_FIELDS
        )
        merged["first_path_std"] = tuple(float(x) for x in std)
    if "diffuse_mean" in data:
        merged["diffuse_mean"] = number(data["diffuse_mean"], place.at("diffuse_mean"))
    if "diffuse_std" in data:
        merged["diffuse_std"] = number(data["diffuse_std"], place.at("diffuse_std"), low=0, low_open=True)
    multipath = merged["min_paths"] > 1 or merged["geometric_p"] < 1
    if landmark_type in ("BS", "SP") and multipath:
        where = place.at("min_paths" if merged["min_paths"] > 1 else "geometric_p")
        found = merged["min_paths"] if merged["min_paths"] > 1 else merged["geometric_p"]
        where.fail(found, f"1 (a {landmark_type} cluster has exactly one path)")
    if multipath:
        for key in _DIFFUSE_FIELDS:
            if merged[key] is None:
                place.at(key).fail(
                    None, "a value (a type with diffuse paths needs diffuse_mean and diffuse_std)"
                )
    else:
        for key in _DIFFUSE_FIELDS:
            if key in data:
                place.at(key).fail(data[key], "no diffuse parameters for a one-path type")
        merged["diffuse_mean"] = merged["diffuse_std"] = None
    return TypeLikelihood(**merged)


def parse_likelihood_tables(value: Any, place: Place, base: LikelihoodModel = TABLE_I) -> LikelihoodModel:
    """The ``likelihood`` table (type -> row) merged over ``base``."""
    data = table(value, place, LANDMARK_TYPES)
    rows = {t: parse_row(row, place.at(t), t, base[t]) for t, row in data.items()}
    return base.with_rows(rows)


def overrides_to_tables(model: LikelihoodModel, base: LikelihoodModel = TABLE_I) -> dict[str, dict[str, Any]]:
    """The rows of ``model`` that differ from ``base``, as TOML tables."""
    return {t: row.to_table() for t, row in model.rows.items() if base.rows.get(t) != row}


def parse_likelihood(data: Any, file: str) -> LikelihoodModel:
    """A parsed ``slam5g-likelihood/1`` document."""
    top = Place(file)
    format_field(data, top, LIKELIHOOD_FORMAT)
    table(data, top, ("format", "likelihood"))
    return parse_likelihood_tables(data.get("likelihood", {}), top.at("likelihood"))


def read_likelihood(path: str | Path) -> LikelihoodModel:
    """Read a ``slam5g-likelihood/1`` file."""
    return parse_likelihood(load_toml(path), str(path))
