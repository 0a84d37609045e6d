"""Metrics of an estimate against the truth (docs/metrics.md §GOSPA, §Mapping, §Vehicle).

- GOSPA (c = 20 m, p = 2, alpha = 2) per step: *overall* over the true surfaces (SM/MR/VR) and
  the estimated ones, position only; *per type* t over the true and estimated landmarks of type t.
  The truth set is every landmark of the scenario at every step.
- Mapping: a surface is matched at step k when the overall assignment pairs it with an estimate
  within c/2 of the right type (a point scatterer: the SP assignment).  Time to map is the first
  matched step, dropouts the later steps at which it is not matched.  Type accuracy: among the
  landmarks those assignments pair within c/2 at the last step, the fraction whose estimate has
  the right type.
- Vehicle: errors per step of position (3-D), heading (wrapped) and clock bias; MAE and RMSE over
  steps k >= 3; the bound's position RMSE over the same steps; NEES of [x, y, heading, B] with
  the reported covariance (null where it is singular).
"""

from __future__ import annotations

import math
from dataclasses import replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from slam5g.backend.estimate import Estimate, MapEntry
from slam5g.gospa import gospa
from slam5g.model.fields import UsageError
from slam5g.model.geometry import wrap
from slam5g.model.measurements import Truth

Array = NDArray[np.float64]
SURFACES = ("SM", "MR", "VR")
FIRST_SCORED_STEP = 3


def _positions(entries: tuple[MapEntry, ...], types: tuple[str, ...]) -> tuple[Array, list[str]]:
    chosen = [e for e in entries if e.type in types]
    return np.array([e.position for e in chosen]).reshape(-1, 3), [e.type for e in chosen]


def _mean(values: list[float]) -> float | None:
    return float(np.mean(values)) if values else None


def map_metrics(
    entries_per_step: list[tuple[MapEntry, ...]], truth: list[tuple[str, Array]], c: float, p: float
):
    """GOSPA per step (overall and per type) and the matched flags (landmarks x steps)."""
    surface_idx = [j for j, (t, _) in enumerate(truth) if t in SURFACES]
    true_surfaces = np.array([truth[j][1] for j in surface_idx]).reshape(-1, 3)
    types_present = sorted({t for t, _ in truth}, key=lambda t: ("SM", "MR", "VR", "SP").index(t))
    overall, per_type = [], {t: [] for t in types_present}
    matched = np.zeros((len(truth), len(entries_per_step)), dtype=bool)
    paired: list[list[tuple[int, str]]] = []
    for k, entries in enumerate(entries_per_step):
        est, est_types = _positions(entries, SURFACES)
        g = gospa(true_surfaces, est, c, p)
        overall.append(g.total)
        paired.append([])
        for i, e in g.pairs:
            j = surface_idx[i]
            if np.linalg.norm(true_surfaces[i] - est[e]) < c / 2:
                paired[k].append((j, est_types[e]))
                matched[j, k] = est_types[e] == truth[j][0]
        for t in types_present:
            idx = [j for j, (tt, _) in enumerate(truth) if tt == t]
            x = np.array([truth[j][1] for j in idx]).reshape(-1, 3)
            y, _ = _positions(entries, (t,))
            gt = gospa(x, y, c, p)
            per_type[t].append(gt.total)
            if t == "SP":
                for i, e in gt.pairs:
                    if np.linalg.norm(x[i] - y[e]) < c / 2:
                        matched[idx[i], k] = True
                        paired[k].append((idx[i], "SP"))
    return overall, per_type, matched, paired


def type_accuracy(paired: list[tuple[int, str]], truth: list[tuple[str, Array]]) -> float | None:
    """The fraction of the paired landmarks (see :func:`map_metrics`) whose estimate has the
    right type; None when nothing is paired.  (docs/metrics.md §Mapping: "matched" already
    requires the type, so the pairing here is that of the assignment alone.)"""
    if not paired:
        return None
    return sum(truth[j][0] == kind for j, kind in paired) / len(paired)


def vehicle_metrics(estimate: Estimate) -> dict[str, Any]:
    truth = estimate.truth
    if truth is None:
        raise UsageError("vehicle metrics need the truth: attach it (slam5g.with_truth) or pass truth=")
    true = truth.trajectory
    est = np.array([s.vehicle for s in estimate.steps])
    covs = np.array([s.vehicle_cov for s in estimate.steps])
    pos = np.linalg.norm(est[:, 0:3] - true[:, 0:3], axis=1)
    heading = np.abs(wrap(est[:, 3] - true[:, 3]))
    bias = np.abs(est[:, 6] - true[:, 6])
    scored = np.arange(len(est)) >= FIRST_SCORED_STEP - 1
    known = estimate.known_vehicle
    nees: list[float | None] | None = None
    if not known:
        nees = []
        err = np.column_stack(
            [
                est[:, 0] - true[:, 0],
                est[:, 1] - true[:, 1],
                wrap(est[:, 3] - true[:, 3]),
                est[:, 6] - true[:, 6],
            ]
        )
        for e, p in zip(err, covs, strict=True):
            try:
                nees.append(float(e @ np.linalg.solve(p, e)))
            except np.linalg.LinAlgError:
                nees.append(None)

    def agg(values: Array, how: str) -> float | None:
        v = values[scored]
        if not v.size:
            return None
        return float(np.mean(v)) if how == "mae" else float(np.sqrt(np.mean(v**2)))

    bound_rmse = None
    if estimate.bound is not None and scored.any():
        std = estimate.bound.vehicle_std[scored]
        bound_rmse = float(np.sqrt(np.mean(std[:, 0] ** 2 + std[:, 1] ** 2)))
    return {
        "position_error": pos.tolist(),
        "heading_error": heading.tolist(),
        "clock_bias_error": bias.tolist(),
        "position_mae": agg(pos, "mae"),
        "heading_mae": agg(heading, "mae"),
        "clock_bias_mae": agg(bias, "mae"),
        "position_rmse": agg(pos, "rmse"),
        "position_bound_rmse": bound_rmse,
        "nees": nees,
    }


def evaluate(
    estimate: Estimate, file: str, c: float = 20.0, p: float = 2.0, truth: Truth | None = None
) -> dict[str, Any]:
    """The metrics object of one result (docs/metrics.md §Metrics file), against ``truth`` (default: the truth
    the pipeline attached to the estimate)."""
    if truth is not None:
        estimate = replace(estimate, truth=truth)
    if estimate.truth is None:
        raise UsageError(f"evaluate: {file} carries no truth; metrics need simulated data or a truth block")
    true_landmarks = list(estimate.truth.landmarks)
    labels = [f"{t}:{j}" for j, (t, _) in enumerate(true_landmarks)]
    overall, per_type, matched, paired = map_metrics([s.map for s in estimate.steps], true_landmarks, c, p)
    time_to_map: dict[str, int | None] = {}
    dropouts: dict[str, int] = {}
    for j, label in enumerate(labels):
        hits = np.flatnonzero(matched[j])
        time_to_map[label] = int(hits[0]) + 1 if hits.size else None
        dropouts[label] = int(np.sum(~matched[j, hits[0] :])) if hits.size else 0
    fin_overall, fin_per_type, _, _ = map_metrics([estimate.final.map], true_landmarks, c, p)
    true = estimate.truth.trajectory
    scored = np.arange(len(true)) >= FIRST_SCORED_STEP - 1
    final_err = np.linalg.norm(estimate.final.trajectory[:, 0:3] - true[:, 0:3], axis=1)[scored]
    return {
        "file": file,
        "backend": estimate.backend,
        "likelihood": estimate.likelihood,
        "rank": estimate.rank,
        "gospa": {"overall": overall, "per_type": per_type, "overall_mean": float(np.mean(overall))},
        "time_to_map": time_to_map,
        "dropouts": dropouts,
        "type_accuracy": type_accuracy(paired[-1], true_landmarks),
        "vehicle": vehicle_metrics(estimate),
        "final": {
            "position_rmse": float(np.sqrt(np.mean(final_err**2))) if final_err.size else None,
            "gospa_overall": fin_overall[0],
            "gospa_per_type": {t: v[0] for t, v in fin_per_type.items()},
        },
        "runtime": {
            "total_s": estimate.runtime.total_s,
            "per_step_s": [s.time_s for s in estimate.steps],
            "peak_memory_mb": estimate.runtime.peak_memory_mb,
        },
    }


def estimator_label(backend: str, rank: int | None) -> str:
    """The backend, with the hypothesis' rank when it is not the best (``run --hypotheses``)."""
    return f"{backend} #{rank}" if rank is not None and rank > 1 else backend


def summary_row(metrics: dict[str, Any]) -> dict[str, str]:
    """The columns of the summary table printed by ``run`` and ``evaluate``."""

    def fmt(x: float | None, digits: int = 3) -> str:
        return "—" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{x:.{digits}f}"

    g = metrics["gospa"]
    v = metrics["vehicle"]
    mapped = [t for t in metrics["time_to_map"].values() if t is not None]
    row = {
        "backend": estimator_label(metrics["backend"], metrics.get("rank")),
        "likelihood": metrics["likelihood"],
        "GOSPA mean [m]": fmt(g["overall_mean"]),
        "GOSPA last [m]": fmt(g["overall"][-1]),
    }
    for t, values in g["per_type"].items():
        row[f"{t} mean [m]"] = fmt(float(np.mean(values)))
    row["mapped"] = f"{len(mapped)}/{len(metrics['time_to_map'])}"
    row["type acc."] = fmt(metrics["type_accuracy"], 2)
    row["pos. MAE [m]"] = fmt(v["position_mae"])
    row["pos. RMSE [m]"] = fmt(v["position_rmse"], 4)
    row["bound RMSE [m]"] = fmt(v["position_bound_rmse"], 4)
    row["final pos. RMSE [m]"] = fmt(metrics["final"]["position_rmse"], 4)
    row["final GOSPA [m]"] = fmt(metrics["final"]["gospa_overall"])
    row["s/step"] = fmt(_mean(metrics["runtime"]["per_step_s"]), 4)
    return row


def table_text(rows: list[dict[str, str]]) -> str:
    """A markdown table of summary rows."""
    if not rows:
        return ""
    keys = list(dict.fromkeys(k for r in rows for k in r))
    lines = ["| " + " | ".join(keys) + " |", "|" + "---|" * len(keys)]
    lines += ["| " + " | ".join(r.get(k, "") for k in keys) + " |" for r in rows]
    return "\n".join(lines)


def compare_rows(metrics: list[dict[str, Any]]) -> list[dict[str, str]]:
    """The columns of ``slam5g compare``: GOSPA per type, MAE and RMSE per state component
    (steps k >= 3, online and final), the bound, and the time per step."""

    def fmt(x: float | None, digits: int = 4) -> str:
        return "—" if x is None else f"{x:.{digits}g}"

    rows = []
    for m in metrics:
        v = m["vehicle"]
        row = {"backend": estimator_label(m["backend"], m.get("rank")), "likelihood": m["likelihood"]}
        for t, values in m["gospa"]["per_type"].items():
            row[f"GOSPA {t} [m]"] = fmt(float(np.mean(values)))
        row["GOSPA [m]"] = fmt(m["gospa"]["overall_mean"])
        row["final GOSPA [m]"] = fmt(m["final"]["gospa_overall"])
        for name, key in (("pos.", "position"), ("heading", "heading"), ("bias", "clock_bias")):
            row[f"{name} MAE"] = fmt(v[f"{key}_mae"])
            errors = np.asarray(v[f"{key}_error"])[FIRST_SCORED_STEP - 1 :]
            row[f"{name} RMSE"] = fmt(float(np.sqrt(np.mean(errors**2))) if errors.size else None)
        row["final pos. RMSE [m]"] = fmt(m["final"]["position_rmse"])
        row["bound pos. RMSE [m]"] = fmt(v["position_bound_rmse"])
        row["s/step"] = fmt(_mean(m["runtime"]["per_step_s"]), 3)
        rows.append(row)
    return rows
