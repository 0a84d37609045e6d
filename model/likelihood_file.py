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

A table may give only some fields of a row; the others keep Table I's values.  The receiver's
fragments, false clusters of several paths (docs/likelihood.md §Fragments), have a row of their
own; without it there are none, as in the paper::

    [likelihood.fragments]
    rate = 0.73                     # per step
    geometric_p = 0.12              # |Z| - 2 ~ Geo(p)
    excess_delay_mean = 14.0        # [m], each later path's τ - τ⁰ ~ Exp(mean)
    toa_range = [150.0, 420.0]      # the first path's box [m]  A table that
``slam5g calibrate`` wrote also says where it came from (docs/calibration.md §Provenance)::

    [calibration]
    scenario = "paper"
    channel = "phy"                 # or "table"
    seeds = "0:20"
    positions = 0                   # random vehicle positions per seed beside the trajectory
    phy = "8f5e5dc8708181bf"        # fingerprint of the radio and estimator (phy channel only)
    report = "calibration-report.json"
    version = "0.1.0"
    estimate = "moments"            # or "robust": median and 1.4826 MAD
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from slam5g.model.channel import CHANNEL_FIELDS
from slam5g.model.documents import load_toml
from slam5g.model.environment import LANDMARK_TYPES
from slam5g.model.fields import Place, entry, format_field, integer, number, table, text, vector
from slam5g.model.likelihood import TABLE_I, FragmentModel, LikelihoodModel, TypeLikelihood
from slam5g.model.limits import (
    MAX_CLUTTER_RATE,
    MAX_DELAY_SPREAD,
    MAX_MIN_PATHS,
    MIN_CHANNEL_STD,
    MIN_DIFFUSE_STD,
    MIN_GEOMETRIC_P,
    bounded,
    toa_range,
)

LIKELIHOOD_FORMAT = "slam5g-likelihood/1"
ROW_FIELDS = (
    "min_paths",
    "geometric_p",
    "first_path_bias",
    "first_path_std",
    "diffuse_mean",
    "diffuse_std",
    "excess_delay_mean",
)
_DIFFUSE_FIELDS = ("diffuse_mean", "diffuse_std")
#: The ``[likelihood.fragments]`` row (:class:`~slam5g.model.likelihood.FragmentModel`).
FRAGMENTS = "fragments"
FRAGMENT_FIELDS = ("rate", "geometric_p", "excess_delay_mean", "toa_range", "landmark_rate")
#: The types that may have fragments of their own (``landmark_rate``): the surfaces.
FRAGMENT_SOURCES = ("SM", "MR", "VR")


def _bounded_channel(values: Any, place: Place) -> None:
    """A first-path bias or std: within ±MAX_DELAY_SPREAD in delay [m] and ±2π in each angle [rad]."""
    for name, x, limit in zip(CHANNEL_FIELDS, values, (MAX_DELAY_SPREAD, *(2 * math.pi,) * 4), strict=True):
        bounded(float(x), place.at(name), limit)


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
        "excess_delay_mean": base.excess_delay_mean,
    }
    if "min_paths" in data:
        merged["min_paths"] = integer(data["min_paths"], place.at("min_paths"), low=1, high=MAX_MIN_PATHS)
    if "geometric_p" in data:
        merged["geometric_p"] = number(
            data["geometric_p"], place.at("geometric_p"), low=MIN_GEOMETRIC_P, high=1
        )
    if "first_path_bias" in data:
        bias = vector(data["first_path_bias"], place.at("first_path_bias"), 5, names=CHANNEL_FIELDS)
        _bounded_channel(bias, place.at("first_path_bias"))
        merged["first_path_bias"] = tuple(float(x) for x in bias)
    if "first_path_std" in data:
        std = vector(
            data["first_path_std"], place.at("first_path_std"), 5, low=MIN_CHANNEL_STD, names=CHANNEL_FIELDS
        )
        _bounded_channel(std, place.at("first_path_std"))
        merged["first_path_std"] = tuple(float(x) for x in std)
    if "diffuse_mean" in data:
        merged["diffuse_mean"] = bounded(data["diffuse_mean"], place.at("diffuse_mean"), MAX_DELAY_SPREAD)
    if "diffuse_std" in data:
        merged["diffuse_std"] = number(
            data["diffuse_std"], place.at("diffuse_std"), low=MIN_DIFFUSE_STD, high=MAX_DELAY_SPREAD
        )
    if "excess_delay_mean" in data:
        where = place.at("excess_delay_mean")
        merged["excess_delay_mean"] = number(
            data["excess_delay_mean"], where, low=MIN_DIFFUSE_STD, high=MAX_DELAY_SPREAD
        )
    multipath = merged["min_paths"] > 1 or merged["geometric_p"] < 1
    if landmark_type != "BS" and merged["excess_delay_mean"] is not None:
        where = place.at("excess_delay_mean")
        where.fail(
            merged["excess_delay_mean"], "no value (only the BS row scores later paths by excess delay)"
        )
    if landmark_type == "SP" and multipath:
        where = place.at("min_paths" if merged["min_paths"] > 1 else "geometric_p")
        found = merged["min_paths"] if merged["min_paths"] > 1 else merged["geometric_p"]
        where.fail(found, "1 (a SP cluster has exactly one path)")
    if landmark_type == "BS":
        if multipath and (merged["min_paths"] > 1 or merged["excess_delay_mean"] is None):
            where = place.at("min_paths" if merged["min_paths"] > 1 else "excess_delay_mean")
            found = merged["min_paths"] if merged["min_paths"] > 1 else None
            where.fail(found, "1 (min_paths), and excess_delay_mean for a BS row of several paths")
        if not multipath and "excess_delay_mean" in data:
            place.at("excess_delay_mean").fail(data["excess_delay_mean"], "no value for a one-path BS row")
        if not multipath:
            merged["excess_delay_mean"] = None
        for key in _DIFFUSE_FIELDS:
            if key in data:
                place.at(key).fail(data[key], "no diffuse parameters for the BS")
        merged["diffuse_mean"] = merged["diffuse_std"] = None
        return TypeLikelihood(**merged)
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


def parse_fragments(value: Any, place: Place, base: FragmentModel) -> FragmentModel:
    """The ``[likelihood.fragments]`` table merged over ``base``, validated."""
    data = table(value, place, FRAGMENT_FIELDS)
    rate = base.rate
    if "rate" in data:
        rate = number(data["rate"], place.at("rate"), low=0, high=MAX_CLUTTER_RATE)
    p = base.geometric_p
    if "geometric_p" in data:
        p = number(data["geometric_p"], place.at("geometric_p"), low=MIN_GEOMETRIC_P, high=1)
    mean = base.excess_delay_mean
    if "excess_delay_mean" in data:
        where = place.at("excess_delay_mean")
        mean = number(data["excess_delay_mean"], where, low=MIN_DIFFUSE_STD, high=MAX_DELAY_SPREAD)
    box = toa_range(data["toa_range"], place.at("toa_range")) if "toa_range" in data else base.toa_range
    if rate > 0 and box is None:
        place.at("toa_range").fail(None, "a TOA range [min, max] when rate > 0")
    landmark_rate = base.landmark_rate
    if "landmark_rate" in data:
        where = place.at("landmark_rate")
        rates = table(data["landmark_rate"], where, FRAGMENT_SOURCES)
        landmark_rate = tuple(
            (kind, number(r, where.at(kind), low=0, high=MAX_CLUTTER_RATE)) for kind, r in rates.items()
        )
    return FragmentModel(rate, p, mean, box, landmark_rate)


def parse_likelihood_tables(value: Any, place: Place, base: LikelihoodModel = TABLE_I) -> LikelihoodModel:
    """The ``likelihood`` table (type -> row, and the fragments' row) merged over ``base``."""
    data = table(value, place, (*LANDMARK_TYPES, FRAGMENTS))
    rows = {t: parse_row(row, place.at(t), t, base[t]) for t, row in data.items() if t != FRAGMENTS}
    model = base.with_rows(rows)
    if FRAGMENTS in data:
        model = model.with_fragments(parse_fragments(data[FRAGMENTS], place.at(FRAGMENTS), base.fragments))
    for kind, rate in model.fragments.landmark_rate:
        if rate > 0 and (kind not in model.rows or not model[kind].multipath):
            where = place.at(FRAGMENTS).at("landmark_rate").at(kind)
            where.fail(rate, f"0 (a {kind} row without diffuse paths has no d̂ law for its fragments)")
    return model


def overrides_to_tables(model: LikelihoodModel, base: LikelihoodModel = TABLE_I) -> dict[str, dict[str, Any]]:
    """The rows of ``model`` that differ from ``base`` (and its fragments, where they differ), as
    TOML tables."""
    out = {t: row.to_table() for t, row in model.rows.items() if base.rows.get(t) != row}
    if model.fragments != base.fragments:
        out[FRAGMENTS] = model.fragments.to_table()
    return out


PROVENANCE_FIELDS = ("scenario", "channel", "seeds", "positions", "phy", "report", "version", "estimate")


@dataclass(frozen=True)
class Provenance:
    """Where a calibrated table came from (its ``[calibration]`` table).

    Attributes
    ----------
    scenario : the scenario's name.
    channel : ``table``, ``phy`` or ``sionna``.
    seeds : the seeds, ``A:B``.
    positions : random vehicle positions per seed beside the trajectory.
    phy : the fingerprint of the radio configuration and the estimator's options
        (:func:`~slam5g.phy.config.phy_fingerprint`; ``phy`` and ``sionna`` channels), else None.
    report : the calibration report's file name, beside the table.
    version : the slam5g version that calibrated it.
    estimate : how the Gaussians were fitted: ``moments`` (mean, std) or ``robust`` (median,
        1.4826 MAD).
    """

    scenario: str
    channel: str
    seeds: str
    positions: int
    phy: str | None
    report: str
    version: str
    estimate: str = "moments"

    def to_table(self) -> dict[str, Any]:
        out = {k: getattr(self, k) for k in PROVENANCE_FIELDS}
        return {k: v for k, v in out.items() if v is not None}


def parse_provenance(value: Any, place: Place) -> Provenance:
    """The ``[calibration]`` table, validated."""
    data = table(value, place, PROVENANCE_FIELDS)
    channel = text(entry(data, "channel", place), place.at("channel"), ("table", "phy", "sionna"))
    phy = None
    if channel != "table":
        phy = text(entry(data, "phy", place), place.at("phy"))
        if len(phy) != 16 or any(c not in "0123456789abcdef" for c in phy):
            place.at("phy").fail(phy, "16 hexadecimal digits (a radio configuration's fingerprint)")
    elif "phy" in data:
        place.at("phy").fail(data["phy"], "no radio fingerprint for the table channel")
    return Provenance(
        scenario=text(entry(data, "scenario", place), place.at("scenario")),
        channel=channel,
        seeds=text(entry(data, "seeds", place), place.at("seeds")),
        positions=integer(entry(data, "positions", place), place.at("positions"), low=0),
        phy=phy,
        report=text(entry(data, "report", place), place.at("report")),
        version=text(entry(data, "version", place), place.at("version")),
        estimate=text(data.get("estimate", "moments"), place.at("estimate"), ("moments", "robust")),
    )


def parse_likelihood_file(data: Any, file: str) -> tuple[LikelihoodModel, Provenance | None]:
    """A parsed ``slam5g-likelihood/1`` document: its rows over Table I, and its provenance when
    it was calibrated."""
    top = Place(file)
    format_field(data, top, LIKELIHOOD_FORMAT)
    table(data, top, ("format", "likelihood", "calibration"))
    model = parse_likelihood_tables(data.get("likelihood", {}), top.at("likelihood"))
    provenance = (
        parse_provenance(data["calibration"], top.at("calibration")) if "calibration" in data else None
    )
    return model, provenance


def parse_likelihood(data: Any, file: str) -> LikelihoodModel:
    """The rows of a parsed ``slam5g-likelihood/1`` document over Table I."""
    return parse_likelihood_file(data, file)[0]


@dataclass(frozen=True, eq=False)
class LikelihoodTable:
    """A likelihood file in memory: its rows over Table I, its provenance (None when it was not
    calibrated) and the file's name."""

    model: LikelihoodModel
    provenance: Provenance | None
    file: str


def read_likelihood(path: str | Path) -> LikelihoodTable:
    """Read a ``slam5g-likelihood/1`` file."""
    return LikelihoodTable(*parse_likelihood_file(load_toml(path), str(path)), str(path))
