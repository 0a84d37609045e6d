"""Result files: one estimate of one backend and likelihood (docs/files.md §Result ``slam5g-result/1``).

A bound that is infinite (a landmark never detected) is written as ``null``.  A sweep trial's
results carry its identity in ``config.identity`` (:attr:`slam5g.sweep.Trial.identity`).  Files are written
atomically (a temporary file renamed into place).
"""

from __future__ import annotations

import json
import math
import re
from pathlib import Path
from typing import Any

import numpy as np

from slam5g.backend.estimate import Bound, Estimate, FinalEstimate, MapEntry, Runtime, StepEstimate
from slam5g.frontend.pmbm import FilterError
from slam5g.model.documents import load_json, write_atomic
from slam5g.model.environment import LANDMARK_TYPES
from slam5g.model.fields import (
    Place,
    boolean,
    covariance,
    entry,
    format_field,
    integer,
    matrix,
    number,
    sequence,
    table,
    text,
    vector,
)
from slam5g.model.likelihood import VARIANTS
from slam5g.model.limits import MAX_COORDINATE, position, state
from slam5g.model.measurements import parse_truth, truth_to_dict

RESULT_FORMAT = "slam5g-result/1"
BACKENDS = ("filter", "smoother", "smoother-hybrid")


#: The largest variance a result may hold [m² or rad²]: a standard deviation of MAX_COORDINATE.
LARGEST_VARIANCE = MAX_COORDINATE**2


def result_name(backend: str, likelihood: str, rank: int = 1) -> str:
    """``result-<backend>-<likelihood>.json``; the smoothing of the rank-th heaviest hypothesis
    (rank >= 2, ``run --hypotheses``) ``result-<backend>-<likelihood>-rank<rank>.json``."""
    suffix = f"-rank{rank}" if rank > 1 else ""
    return f"result-{backend}-{likelihood}{suffix}.json"


def _map_to_list(entries: tuple[MapEntry, ...]) -> list[dict[str, Any]]:
    return [
        {
            "type": e.type,
            "position": e.position.tolist(),
            "cov": e.cov.tolist(),
            "existence": e.existence,
            **({"type_posterior": e.type_posterior} if e.type_posterior is not None else {}),
        }
        for e in entries
    ]


def estimate_to_dict(estimate: Estimate) -> dict[str, Any]:
    """The JSON document of an estimate."""
    doc: dict[str, Any] = {
        "format": RESULT_FORMAT,
        "backend": estimate.backend,
        "likelihood": estimate.likelihood,
        "config": {
            **estimate.config,
            "known_vehicle": estimate.known_vehicle,
            **({"rank": estimate.rank} if estimate.rank is not None else {}),
        },
        "steps": [
            {
                "k": s.k,
                "vehicle": s.vehicle.tolist(),
                "vehicle_cov": s.vehicle_cov.tolist(),
                "map": _map_to_list(s.map),
                "time_s": s.time_s,
            }
            for s in estimate.steps
        ],
        "final": {
            "trajectory": estimate.final.trajectory.tolist(),
            "trajectory_cov": estimate.final.trajectory_cov.tolist(),
            "map": _map_to_list(estimate.final.map),
        },
        "runtime": {"total_s": estimate.runtime.total_s, "peak_memory_mb": estimate.runtime.peak_memory_mb},
    }
    if estimate.bound is not None:
        doc["bound"] = {
            "vehicle_std": estimate.bound.vehicle_std.tolist(),
            "landmark_std": [
                None if not np.all(np.isfinite(s)) else s.tolist() for s in estimate.bound.landmark_std
            ],
        }
    if estimate.truth is not None:
        doc["truth"] = truth_to_dict(estimate.truth)
    return doc


def _non_finite(doc: Any, place: Place) -> tuple[Place, float] | None:
    """The first place in a document that holds a NaN or an infinity, and its value."""
    if isinstance(doc, float):
        return None if math.isfinite(doc) else (place, doc)
    items = doc.items() if isinstance(doc, dict) else enumerate(doc) if isinstance(doc, list) else ()
    for key, value in items:
        step = f"step {key + 1}" if place.trail == ("steps",) else key
        found = _non_finite(
            value, place.at(step) if place.trail != ("steps",) else Place(place.file, (step,))
        )
        if found is not None:
            return found
    return None


def write_result(estimate: Estimate, path: str | Path) -> Path:
    """Write an estimate atomically; returns the path.

    Raises
    ------
    FilterError
        when the estimate holds a NaN or an infinity (the estimator diverged on its inputs),
        naming the file and the first such place; nothing is written."""
    doc = estimate_to_dict(estimate)
    found = _non_finite(doc, Place(str(path)))
    if found is not None:
        where, value = found
        raise FilterError(
            f"{path}: {where}: the {estimate.backend} estimate ({estimate.likelihood}) is {value}: the "
            "estimator diverged on these inputs, and nothing was written"
        )
    return write_atomic(path, json.dumps(doc, allow_nan=False))


def _parse_map(value: Any, place: Place) -> tuple[MapEntry, ...]:
    out = []
    for i, item in enumerate(sequence(value, place)):
        at = place.at(i)
        data = table(item, at, ("type", "position", "cov", "existence", "type_posterior"))
        posterior = None
        if "type_posterior" in data:
            p_at = at.at("type_posterior")
            raw = table(data["type_posterior"], p_at, LANDMARK_TYPES[1:])
            posterior = {kind: number(p, p_at.at(kind), low=0, high=1) for kind, p in raw.items()}
        out.append(
            MapEntry(
                text(entry(data, "type", at), at.at("type"), LANDMARK_TYPES[1:]),
                position(entry(data, "position", at), at.at("position")),
                covariance(entry(data, "cov", at), at.at("cov"), 3, LARGEST_VARIANCE),
                number(entry(data, "existence", at), at.at("existence"), low=0, high=1),
                posterior,
            )
        )
    return tuple(out)


def parse_result(data: Any, file: str) -> Estimate:
    """A parsed result document, validated."""
    top = Place(file)
    format_field(data, top, RESULT_FORMAT)
    table(
        data,
        top,
        ("format", "backend", "likelihood", "config", "steps", "final", "bound", "runtime", "truth"),
    )
    raw_steps = sequence(entry(data, "steps", top), top.at("steps"), min_length=1)
    steps = []
    for i, raw in enumerate(raw_steps):
        at = top.at(f"step {i + 1}")
        s = table(raw, at, ("k", "vehicle", "vehicle_cov", "map", "time_s"))
        steps.append(
            StepEstimate(
                integer(entry(s, "k", at), at.at("k"), low=i + 1, high=i + 1),
                state(entry(s, "vehicle", at), at.at("vehicle")),
                covariance(entry(s, "vehicle_cov", at), at.at("vehicle_cov"), 4, LARGEST_VARIANCE),
                _parse_map(entry(s, "map", at), at.at("map")),
                number(entry(s, "time_s", at), at.at("time_s"), low=0),
            )
        )
    n = len(steps)
    fin_at = top.at("final")
    fin = table(entry(data, "final", top), fin_at, ("trajectory", "trajectory_cov", "map"))
    covs = sequence(entry(fin, "trajectory_cov", fin_at), fin_at.at("trajectory_cov"), length=n)
    final = FinalEstimate(
        np.array(
            [
                state(row, fin_at.at("trajectory").at(i))
                for i, row in enumerate(
                    sequence(entry(fin, "trajectory", fin_at), fin_at.at("trajectory"), length=n)
                )
            ]
        ).reshape(n, 7),
        np.array(
            [
                covariance(c, fin_at.at("trajectory_cov").at(i), 4, LARGEST_VARIANCE)
                for i, c in enumerate(covs)
            ]
        ).reshape(n, 4, 4),
        _parse_map(entry(fin, "map", fin_at), fin_at.at("map")),
    )
    rt_at = top.at("runtime")
    rt = table(entry(data, "runtime", top), rt_at, ("total_s", "peak_memory_mb"))
    runtime = Runtime(
        number(entry(rt, "total_s", rt_at), rt_at.at("total_s"), low=0),
        number(entry(rt, "peak_memory_mb", rt_at), rt_at.at("peak_memory_mb"), low=0),
    )
    truth = parse_truth(data["truth"], top.at("truth"), n) if "truth" in data else None
    config = dict(table(entry(data, "config", top), top.at("config")))
    known_vehicle = boolean(config.pop("known_vehicle", False), top.at("config").at("known_vehicle"))
    rank = config.pop("rank", None)
    if rank is not None:
        rank = integer(rank, top.at("config").at("rank"), low=1)
    identity = config.get("identity", "0" * 64)
    if not (isinstance(identity, str) and re.fullmatch(r"[0-9a-f]{64}", identity)):
        top.at("config").at("identity").fail(identity, "64 hex digits (a sweep trial's identity)")
    bound = None
    if "bound" in data:
        b_at = top.at("bound")
        b = table(data["bound"], b_at, ("vehicle_std", "landmark_std"))
        stds = sequence(entry(b, "landmark_std", b_at), b_at.at("landmark_std"))
        landmark = np.array(
            [
                [math.inf] * 3 if s is None else vector(s, b_at.at("landmark_std").at(i), 3, low=0)
                for i, s in enumerate(stds)
            ]
        ).reshape(-1, 3)
        bound = Bound(matrix(entry(b, "vehicle_std", b_at), b_at.at("vehicle_std"), n, 4, low=0), landmark)
    return Estimate(
        backend=text(entry(data, "backend", top), top.at("backend"), BACKENDS),
        likelihood=text(entry(data, "likelihood", top), top.at("likelihood"), VARIANTS),
        config=config,
        known_vehicle=known_vehicle,
        rank=rank,
        steps=tuple(steps),
        final=final,
        runtime=runtime,
        bound=bound,
        truth=truth,
    )


def read_result(path: str | Path) -> Estimate:
    """Read and validate a result file."""
    return parse_result(load_json(path), str(path))
