"""``slam5g report DIR``: aggregate a sweep into tables (mean and 95 % interval over seeds) and
figures reproducing the paper's Fig. "GOSPA" (per type over time), Fig. "GOSPA_VAs" (overall)
and Fig. "positioning" (MAE bars), plus filter vs smoother vs bound; markdown with the PNGs.
"""

from __future__ import annotations

import math
from collections import defaultdict
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
from scipy import stats

from slam5g.metrics import FIRST_SCORED_STEP, evaluate
from slam5g.model.documents import write_atomic
from slam5g.model.fields import UsageError
from slam5g.results import read_result
from slam5g.sweep import ERROR_FILE, TRIALS

QUANTITIES = (
    ("GOSPA mean [m]", lambda m: m["gospa"]["overall_mean"]),
    ("final GOSPA [m]", lambda m: m["final"]["gospa_overall"]),
    ("position MAE [m]", lambda m: m["vehicle"]["position_mae"]),
    ("heading MAE [rad]", lambda m: m["vehicle"]["heading_mae"]),
    ("clock-bias MAE [m]", lambda m: m["vehicle"]["clock_bias_mae"]),
    ("final position RMSE [m]", lambda m: m["final"]["position_rmse"]),
    ("bound position RMSE [m]", lambda m: m["vehicle"]["position_bound_rmse"]),
    ("s/step", lambda m: float(np.mean(m["runtime"]["per_step_s"]))),
)


VEHICLE_QUANTITIES = {
    "position MAE [m]",
    "heading MAE [rad]",
    "clock-bias MAE [m]",
    "final position RMSE [m]",
    "bound position RMSE [m]",
}


def interval(values: list[float]) -> tuple[float, float]:
    """Mean and the half-width of its 95 % t-interval (nan for one value)."""
    v = np.asarray(values, dtype=float)
    if v.size < 2:
        return float(v.mean()), float("nan")
    return float(v.mean()), float(stats.t.ppf(0.975, v.size - 1) * v.std(ddof=1) / np.sqrt(v.size))


class Group(NamedTuple):
    """What the results averaged together share: runs of different lengths (sweeps with other
    ``--steps`` into one folder) are different groups."""

    scenario: str
    backend: str
    likelihood: str
    particles: int
    known_vehicle: bool
    steps: int


def collect(out: Path) -> tuple[dict[Group, list[dict[str, Any]]], dict[Group, list], list[str]]:
    """Metrics of every result of a sweep, grouped (:class:`Group`); the estimates too (for the
    error curves); the failed trials (a stale ``error.txt`` beside newer results does not
    count).  A result whose metrics are not finite (positions so large that their squares
    overflow) is refused, naming its file, rather than averaged into ``inf``."""
    groups: dict[Group, list[dict[str, Any]]] = defaultdict(list)
    estimates: dict[Group, list] = defaultdict(list)
    for path in sorted((out / TRIALS).glob("*/result-*.json")):
        est = read_result(path)
        key = Group(
            est.config.get("scenario", "?"),
            est.backend,
            est.likelihood,
            int(est.config.get("particles", 1)),
            est.known_vehicle,
            len(est.steps),
        )
        metrics = evaluate(est, str(path))
        for name, get in QUANTITIES:
            value = get(metrics)
            if value is not None and not math.isfinite(value):
                raise UsageError(
                    f"{path}: {name} is {value}; expected a finite number (the result's values overflow)"
                )
        groups[key].append(metrics)
        estimates[key].append(est)
    failed = sorted(p.parent.name for p in (out / TRIALS).glob(f"*/{ERROR_FILE}") if _failed(p))
    return dict(groups), dict(estimates), failed


def _failed(error: Path) -> bool:
    """Whether a trial's ``error.txt`` is its last attempt's: newer than every result beside it
    (an attempt writes it after any result; an older one is of an earlier, since redone attempt)."""
    written = error.stat().st_mtime_ns
    return all(p.stat().st_mtime_ns < written for p in error.parent.glob("result-*.json"))


def _label(key: Group) -> str:
    vehicle = "known vehicle" if key.known_vehicle else f"{key.particles} particles"
    return f"{key.backend}, {key.likelihood}, {vehicle}, {key.steps} steps"


def _mean_metrics(key: Group, runs: list[dict[str, Any]]) -> dict[str, Any]:
    per_type = {
        t: np.mean([r["gospa"]["per_type"][t] for r in runs], axis=0).tolist()
        for t in runs[0]["gospa"]["per_type"]
    }
    return {
        "backend": key.backend,
        "likelihood": key.likelihood,
        "gospa": {
            "per_type": per_type,
            "overall": np.mean([r["gospa"]["overall"] for r in runs], axis=0).tolist(),
        },
    }


def headline(groups: dict[Group, list[dict[str, Any]]]) -> str:
    keys = [q for q, _ in QUANTITIES]
    lines = [
        "| scenario | estimator | seeds | " + " | ".join(keys) + " |",
        "|---|---|---|" + "---|" * len(keys),
    ]
    for key in sorted(groups):
        runs = groups[key]
        cells = []
        for name, get in QUANTITIES:
            values = [get(r) for r in runs if get(r) is not None]
            if not values or (
                key.known_vehicle and name in VEHICLE_QUANTITIES
            ):  # a known vehicle has no error
                cells.append("—")
                continue
            mean, half = interval(values)
            cells.append(f"{mean:.4g} ± {half:.2g}" if np.isfinite(half) else f"{mean:.4g}")
        lines.append(f"| {key.scenario} | {_label(key)} | {len(runs)} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _time_to_map(groups: dict[Group, list[dict[str, Any]]]) -> str:
    lines = [
        "| scenario | estimator | landmark | median time to map | mapped by step 2 | mapped by step 4 |",
        "|---|---|---|---|---|---|",
    ]
    for key in sorted(groups):
        if key.backend != "filter":
            continue
        runs = groups[key]
        for label in runs[0]["time_to_map"]:
            t = [r["time_to_map"][label] for r in runs]
            got = [x for x in t if x is not None]
            med = f"{np.median(got):.0f}" if got else "—"
            by2 = np.mean([x is not None and x <= 2 for x in t])
            by4 = np.mean([x is not None and x <= 4 for x in t])
            lines.append(f"| {key.scenario} | {_label(key)} | {label} | {med} | {by2:.0%} | {by4:.0%} |")
    return "\n".join(lines)


def figures(groups: dict[Group, list[dict[str, Any]]], estimates: dict[Group, list], out: Path) -> list[str]:
    import matplotlib.pyplot as plt

    from slam5g.plots import BACKEND_COLOUR, STYLE, plot_gospa_overall, plot_gospa_per_type

    names = []
    filters = [k for k in sorted(groups) if k.backend == "filter"]
    if filters:
        means = [_mean_metrics(k, groups[k]) for k in filters]
        plot_gospa_per_type(means, out / "report-gospa-per-type.png")
        plot_gospa_overall(means, out / "report-gospa-overall.png")
        names += ["report-gospa-per-type.png", "report-gospa-overall.png"]
    slam = [k for k in sorted(groups) if not k.known_vehicle]
    if slam:
        fig, axes = plt.subplots(1, 3, figsize=(12, 3.8))
        for ax, (title, key) in zip(
            axes,
            (
                ("position MAE [m]", "position_mae"),
                ("heading MAE [rad]", "heading_mae"),
                ("clock-bias MAE [m]", "clock_bias_mae"),
            ),
            strict=True,
        ):
            stats_ = [interval([r["vehicle"][key] for r in groups[k]]) for k in slam]
            ax.bar(
                range(len(slam)),
                [s[0] for s in stats_],
                yerr=[0 if not np.isfinite(s[1]) else s[1] for s in stats_],
                color=[BACKEND_COLOUR.get(k.backend) for k in slam],
                capsize=4,
            )
            for i, k in enumerate(slam):
                if k.likelihood == "specular":
                    ax.patches[i].set_hatch("//")
            ax.set_xticks(range(len(slam)), [_label(k) for k in slam], rotation=25, ha="right", fontsize=7)
            ax.set_title(title)
            ax.grid(alpha=0.3, axis="y")
        fig.tight_layout()
        fig.savefig(out / "report-positioning.png", dpi=110)
        plt.close(fig)
        fig, ax = plt.subplots(figsize=(7, 4))
        for k in slam:
            errs = [
                np.linalg.norm(e.final.trajectory[:, :3] - e.truth.trajectory[:, :3], axis=1)
                for e in estimates[k]
            ]
            ax.semilogy(
                np.arange(1, len(errs[0]) + 1),
                np.mean(errs, axis=0),
                STYLE.get(k.likelihood, "-"),
                color=BACKEND_COLOUR.get(k.backend),
                label=_label(k),
            )
            if k.backend == "smoother":
                b = np.mean(
                    [np.hypot(e.bound.vehicle_std[:, 0], e.bound.vehicle_std[:, 1]) for e in estimates[k]],
                    axis=0,
                )
                ax.semilogy(np.arange(1, len(b) + 1), b, ":", color="k", label=f"batch bound, {k.likelihood}")
        ax.set_xlabel("time step")
        ax.set_ylabel("final position error [m], mean over seeds")
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=7)
        fig.tight_layout()
        fig.savefig(out / "report-filter-smoother.png", dpi=110)
        plt.close(fig)
        names += ["report-positioning.png", "report-filter-smoother.png"]
    return names


def report(out: Path) -> str:
    """Write ``DIR/report.md`` and its figures; returns the headline table."""
    groups, estimates, failed = collect(out)
    if not groups:
        raise UsageError(f"{out}: no result files under {out / TRIALS}; run slam5g sweep first")
    table = headline(groups)
    names = figures(groups, estimates, out)
    text = [
        f"# Sweep report: {out}",
        "",
        "Means over seeds with the half-width of their 95 % t-interval; vehicle "
        f"aggregates over steps k >= {FIRST_SCORED_STEP}.",
        "",
        table,
        "",
        "## Time to map",
        "",
        _time_to_map(groups),
        "",
    ]
    text += [f"![{n}]({n})" for n in names]
    if failed:
        text += [
            "",
            "## Failed trials",
            "",
            *[f"- {name} (see trials/{name}/{ERROR_FILE})" for name in failed],
        ]
    write_atomic(out / "report.md", "\n".join(text) + "\n")
    return table
