"""Measurement files: what a channel estimator delivers, with optional truth (docs/files.md §Measurements).

::

    {"format": "slam5g-measurements/1", "dt": 0.5, "base_station": [0, 0, 40],
     "steps": [{"k": 1, "clusters": [{"paths": [[tau, aoa_az, aoa_el, aod_az, aod_el], ...],
                                      "source": "VR:2"}, ...]}, ...],
     "truth": {"trajectory": [[x, y, z, heading, speed, turn_rate, clock_bias], ...],
               "landmarks": [{"type": "SM", "virtual_anchor": [x, y, z]}, ...,
                             {"type": "SP", "position": [x, y, z]}]},
     "channel": {"kind": "phy", "phy": {...}}}

``channel`` (optional) says what made the clusters: the physical layer records its radio
configuration there (``slam5g.phy.config.phy_record``, read back by ``parse_phy``), so that a
likelihood table calibrated on another radio can be noticed (docs/calibration.md §Provenance).
The reader wraps azimuths into (-pi, pi] and sorts each cluster's paths by TOA (path 0 is then the
shortest delay, docs/conventions.md §Clusters); everything else that is not as specified is an error.
"""

from __future__ import annotations

import json
import math
import re
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from slam5g.model.channel import CHANNEL_FIELDS
from slam5g.model.documents import load_json, write_atomic
from slam5g.model.environment import LANDMARK_TYPES
from slam5g.model.fields import (
    Place,
    UsageError,
    entry,
    format_field,
    integer,
    number,
    sequence,
    table,
    text,
    vector,
)
from slam5g.model.geometry import wrap
from slam5g.model.limits import (
    MAX_AZIMUTH,
    MAX_CLUSTERS_PER_STEP,
    MAX_DT,
    MAX_PATHS_PER_CLUSTER,
    MAX_TOA,
    bounded,
    position,
    state,
)

Array = NDArray[np.float64]

MEASUREMENTS_FORMAT = "slam5g-measurements/1"
_SOURCE = re.compile(r"^(SM|MR|VR|SP):(0|[1-9][0-9]*)$")


@dataclass(frozen=True, eq=False)
class Cluster:
    """A cluster of paths from one source: (L, 5) paths sorted by TOA, and its truth label."""

    paths: Array
    source: str | None = None

    @property
    def size(self) -> int:
        return len(self.paths)


@dataclass(frozen=True, eq=False)
class Step:
    """The clusters of one time step k (1-based)."""

    k: int
    clusters: tuple[Cluster, ...]


@dataclass(frozen=True, eq=False)
class Truth:
    """Ground truth: the vehicle state of every step and the landmarks (type, VA or point)."""

    trajectory: Array
    landmarks: tuple[tuple[str, Array], ...]


@dataclass(frozen=True, eq=False)
class Measurements:
    """A measurement file in memory."""

    dt: float
    base_station: Array
    steps: tuple[Step, ...]
    truth: Truth | None = None
    channel: dict[str, Any] | None = None

    def truncated(self, steps: int) -> Measurements:
        """The first ``steps`` steps."""
        if not 1 <= steps <= len(self.steps):
            raise UsageError(f"--steps is {steps}, expected 1..{len(self.steps)} for these measurements")
        truth = self.truth and replace(self.truth, trajectory=self.truth.trajectory[:steps])
        return replace(self, steps=self.steps[:steps], truth=truth)


def parse_source(label: str) -> tuple[str, int | None]:
    """``"BS"`` -> ("BS", None), ``"clutter"`` -> ("clutter", None), ``"MR:3"`` -> ("MR", 3)."""
    if label in ("BS", "clutter"):
        return label, None
    match = _SOURCE.match(label)
    if match is None:
        raise ValueError(f"source {label!r}: expected BS, clutter or TYPE:index")
    return match.group(1), int(match.group(2))


def _parse_paths(value: Any, place: Place) -> Array:
    items = sequence(value, place.at("paths"), min_length=1)
    if len(items) > MAX_PATHS_PER_CLUSTER:
        place.at("paths").fail(f"{len(items)} paths", f"at most {MAX_PATHS_PER_CLUSTER} paths in a cluster")
    paths = np.empty((len(items), 5))
    for i, item in enumerate(items):
        where = place.at(f"path {i}")
        paths[i] = vector(item, where, 5, names=CHANNEL_FIELDS)
        bounded(paths[i, 0], where.at(CHANNEL_FIELDS[0]), MAX_TOA)
        for j in (1, 3):
            bounded(paths[i, j], where.at(CHANNEL_FIELDS[j]), MAX_AZIMUTH)
        for j in (2, 4):
            if abs(paths[i, j]) > math.pi / 2:
                where.at(CHANNEL_FIELDS[j]).fail(item[j], "an elevation in [-pi/2, pi/2]")
    paths[:, [1, 3]] = wrap(paths[:, [1, 3]])
    return paths[np.argsort(paths[:, 0], kind="stable")]


def parse_truth(value: Any, place: Place, n_steps: int) -> Truth:
    """The ``truth`` block: ``n_steps`` states and the true landmarks."""
    data = table(value, place, ("trajectory", "landmarks"))
    rows = sequence(entry(data, "trajectory", place), place.at("trajectory"), length=n_steps)
    trajectory = np.array([state(r, place.at("trajectory").at(i)) for i, r in enumerate(rows)])
    landmarks = []
    for j, item in enumerate(sequence(entry(data, "landmarks", place, []), place.at("landmarks"))):
        where = place.at("landmarks").at(j)
        record = table(item, where, ("type", "virtual_anchor", "position"))
        kind = text(entry(record, "type", where), where.at("type"), LANDMARK_TYPES[1:])
        key = "position" if kind == "SP" else "virtual_anchor"
        table(record, where, ("type", key))
        landmarks.append((kind, position(entry(record, key, where), where.at(key))))
    return Truth(trajectory.reshape(n_steps, 7), tuple(landmarks))


def _check_source(label: str, place: Place, truth: Truth | None) -> None:
    try:
        kind, index = parse_source(label)
    except ValueError:
        place.fail(label, 'a source "BS", "clutter" or "TYPE:index" with TYPE one of SM, MR, VR, SP')
    if index is not None and truth is not None:
        if index >= len(truth.landmarks):
            place.fail(label, f"a landmark index below {len(truth.landmarks)} (the truth's landmarks)")
        if truth.landmarks[index][0] != kind:
            place.fail(label, f"type {truth.landmarks[index][0]} (truth landmark {index})")


def parse_measurements(data: Any, file: str) -> Measurements:
    """A parsed ``slam5g-measurements/1`` document, validated (docs/files.md §Measurements)."""
    top = Place(file)
    format_field(data, top, MEASUREMENTS_FORMAT)
    table(data, top, ("format", "dt", "base_station", "steps", "truth", "channel"))
    dt = number(entry(data, "dt", top), top.at("dt"), low=0, high=MAX_DT, low_open=True)
    bs = position(entry(data, "base_station", top), top.at("base_station"))
    raw_steps = sequence(entry(data, "steps", top), top.at("steps"), min_length=1)
    truth = parse_truth(data["truth"], top.at("truth"), len(raw_steps)) if "truth" in data else None
    steps = []
    for i, raw in enumerate(raw_steps):
        where = top.at(f"step {i + 1}")
        record = table(raw, where, ("k", "clusters"))
        integer(entry(record, "k", where), where.at("k"), low=i + 1, high=i + 1)
        clusters = []
        raw_clusters = sequence(entry(record, "clusters", where), where.at("clusters"))
        if len(raw_clusters) > MAX_CLUSTERS_PER_STEP:
            where.at("clusters").fail(
                f"{len(raw_clusters)} clusters", f"at most {MAX_CLUSTERS_PER_STEP} clusters in a step"
            )
        for c, raw_cluster in enumerate(raw_clusters):
            at = where.at(f"cluster {c}")
            cl = table(raw_cluster, at, ("paths", "source"))
            source = None
            if "source" in cl:
                source = text(cl["source"], at.at("source"))
                _check_source(source, at.at("source"), truth)
            clusters.append(Cluster(_parse_paths(entry(cl, "paths", at), at), source))
        steps.append(Step(i + 1, tuple(clusters)))
    channel = _parse_channel(data["channel"], top.at("channel")) if "channel" in data else None
    return Measurements(dt, bs, tuple(steps), truth, channel)


#: What can make measurements, as a file's ``channel.kind`` records it.
CHANNEL_KINDS = ("table", "phy", "sionna")


def _parse_channel(value: Any, place: Place) -> dict[str, Any]:
    """``{"kind": "phy", "phy": {...}, "estimator": {...}}``: the kind checked here, the radio
    record (a table) by the physical layer when it is used; the estimator's and the grouping's
    options (``estimator``: ``{"estimation": {...}, "clustering": {...}}``, absent in files made
    before they were recorded) are fingerprinted with the radio; ``sionna`` (ray-traced paths)
    also records its ``raytrace`` settings."""
    record = table(value, place, ("kind", "phy", "raytrace", "estimator"))
    kind = text(entry(record, "kind", place), place.at("kind"), CHANNEL_KINDS)
    if kind != "sionna" and "raytrace" in record:
        place.at("raytrace").fail(record["raytrace"], f"no ray-tracer settings for the {kind} channel")
    if kind != "table":
        table(entry(record, "phy", place), place.at("phy"))
        if "estimator" in record:
            options = table(record["estimator"], place.at("estimator"), ("estimation", "clustering"))
            for key in ("estimation", "clustering"):
                table(entry(options, key, place.at("estimator")), place.at("estimator").at(key))
    else:
        for key in ("phy", "estimator"):
            if key in record:
                place.at(key).fail(record[key], f"no {key} record for the table channel")
    return dict(record)


def read_measurements(path: str | Path) -> Measurements:
    """Read and validate a measurement JSON file."""
    return parse_measurements(load_json(path), str(path))


def measurements_to_dict(m: Measurements) -> dict[str, Any]:
    """The JSON document of a measurement set."""
    doc: dict[str, Any] = {
        "format": MEASUREMENTS_FORMAT,
        "dt": m.dt,
        "base_station": m.base_station.tolist(),
        "steps": [
            {
                "k": s.k,
                "clusters": [
                    {"paths": c.paths.tolist(), **({"source": c.source} if c.source is not None else {})}
                    for c in s.clusters
                ],
            }
            for s in m.steps
        ],
    }
    if m.truth is not None:
        doc["truth"] = truth_to_dict(m.truth)
    if m.channel is not None:
        doc["channel"] = m.channel
    return doc


def truth_to_dict(truth: Truth) -> dict[str, Any]:
    """The ``truth`` block of a measurement or result file."""
    return {
        "trajectory": truth.trajectory.tolist(),
        "landmarks": [
            {"type": t, ("position" if t == "SP" else "virtual_anchor"): x.tolist()}
            for t, x in truth.landmarks
        ],
    }


def write_measurements(m: Measurements, path: str | Path) -> None:
    """Write a measurement file atomically (temporary file + rename)."""
    write_atomic(path, json.dumps(measurements_to_dict(m), allow_nan=False))
