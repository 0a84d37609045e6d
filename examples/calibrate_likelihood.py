"""Calibrate the likelihood on the physical layer and draw the paper's Figs. 3-5 for VR and MR.

Runs ``slam5g calibrate`` (docs/calibration.md §Runs) over ``--seeds`` of the scenario (resuming
from ``--work`` when its records are there), then draws, for the VR and the MR type:

- Fig. 3: the histogram of the cluster size |Z| with the fitted min_paths + Geo(p);
- Fig. 4: the histogram of the first path's delay minus the specular delay, τ⁰ − h_τ, with its
  Gaussian N(bias, std²);
- Fig. 5: the histogram of the diffuse distances d̂ with their Gaussian N(μ, σ²);

each with Table I's curve beside the fit, and prints the calibrated table beside Table I with the
95 % intervals (bootstrap over seeds).  Writes ``calibrated.toml``, ``calibration-report.json``,
``figs-3-5.png`` and ``calibration.md`` into ``--out``.

    python examples/calibrate_likelihood.py [SCENARIO] [--seeds 0:20] [--positions 10]
        [--channel phy] [--estimate moments|robust] [--steps K] [--work DIR] [--out calibration]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import scipy.stats

from slam5g.calibrate import (
    Calibration,
    CalibrationRequest,
    CalibrationRun,
    read_records,
    run_calibrate,
    summary_table,
)
from slam5g.catalog import load_scenario
from slam5g.model.likelihood import TABLE_I, TypeLikelihood
from slam5g.model.scenario import scenario_to_dict
from slam5g.phy.statistics import RunRecords, TypeRecords
from slam5g.sweep import parse_seeds


def geometric_pmf(row: TypeLikelihood, n: np.ndarray) -> np.ndarray:
    """P(|Z| = n | m) of a row."""
    return np.exp(row.log_size(n))


def draw(records: dict[str, TypeRecords], result: Calibration, path: Path) -> Path:
    """Figs. 3-5 (columns) for each of VR and MR (rows) that has diffuse paths."""
    kinds = [k for k in ("VR", "MR") if k in result.fits and result.model[k].multipath]
    fig, axes = plt.subplots(len(kinds), 3, figsize=(13, 3.6 * len(kinds)), squeeze=False)
    for row_axes, kind in zip(axes, kinds, strict=True):
        rec, fitted, paper = records[kind], result.model[kind], TABLE_I[kind]
        ax = row_axes[0]
        n = np.arange(1, max(int(rec.size.max()), paper.min_paths + 10) + 1)
        ax.hist(rec.size, bins=np.arange(0.5, n[-1] + 1.5), density=True, color="0.75", label="estimator")
        ax.plot(
            n,
            geometric_pmf(fitted, n),
            "o-",
            ms=3,
            label=f"{fitted.min_paths} + Geo({fitted.geometric_p:.2f})",
        )
        ax.plot(
            n,
            geometric_pmf(paper, n),
            "s--",
            ms=3,
            label=f"Table I: {paper.min_paths} + Geo({paper.geometric_p})",
        )
        ax.set(title=f"{kind}: cluster size (Fig. 3)", xlabel="|Z|", ylabel="frequency")
        for ax, sample, (mean, std), (p_mean, p_std), title, label in (
            (
                row_axes[1],
                rec.first[:, 0],
                (fitted.first_path_bias[0], fitted.first_path_std[0]),
                (paper.first_path_bias[0], paper.first_path_std[0]),
                "first path delay (Fig. 4)",
                "τ⁰ − h_τ [m]",
            ),
            (
                row_axes[2],
                rec.diffuse,
                (fitted.diffuse_mean, fitted.diffuse_std),
                (paper.diffuse_mean, paper.diffuse_std),
                "diffuse distance (Fig. 5)",
                "d̂ [m]",
            ),
        ):
            lo, hi = np.percentile(sample, [0.5, 99.5])
            ax.hist(sample, bins=60, range=(lo, hi), density=True, color="0.75", label="estimator")
            x = np.linspace(lo, hi, 400)
            ax.plot(x, scipy.stats.norm.pdf(x, mean, std), label=f"N({mean:.3g}, {std:.3g}²)")
            ax.plot(x, scipy.stats.norm.pdf(x, p_mean, p_std), "--", label=f"Table I: N({p_mean}, {p_std}²)")
            ax.set(title=f"{kind}: {title}", xlabel=label, ylabel="density")
        for ax in row_axes:
            ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("scenario", nargs="?", default="paper")
    parser.add_argument("--seeds", default="0:20")
    parser.add_argument("--positions", type=int, default=10)
    parser.add_argument("--channel", default="phy", choices=("phy", "table"))
    parser.add_argument("--steps", type=int, help="truncate the scenario (a quick look)")
    parser.add_argument("--resamples", type=int, default=200)
    parser.add_argument("--estimate", default="moments", choices=("moments", "robust"))
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--work", help="the runs' records (default OUT/runs)")
    parser.add_argument("--out", default="calibration")
    args = parser.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    scenario = load_scenario(args.scenario)
    if args.steps is not None:
        scenario = scenario.truncated(args.steps)
    request = CalibrationRequest(
        scenario_name=args.scenario,
        scenario=scenario,
        seeds=parse_seeds(args.seeds),
        channel=args.channel,
        positions=args.positions,
        table=out / "calibrated.toml",
        report=out / "calibration-report.json",
        work=Path(args.work) if args.work else out / "runs",
        workers=args.workers,
        resamples=args.resamples,
        estimate=args.estimate,
    )
    result, summary = run_calibrate(request, progress=True)
    if result is None:
        raise SystemExit(f"calibration failed: {summary['failed']}")
    doc = scenario_to_dict(scenario)
    runs = [
        read_records(CalibrationRun(args.scenario, doc, s, args.channel, args.positions), request.work)
        for s in request.seeds
    ]
    pooled = RunRecords.concatenate([r for r in runs if r is not None])
    figure = draw(dict(pooled.types), result, out / "figs-3-5.png")
    table = summary_table(result)
    header = (
        f"# Calibration of `{scenario.name}` ({args.channel} channel), seeds {args.seeds}, "
        f"{args.positions} random positions per seed\n\n{result.runs} runs, {result.steps} steps. "
        "Each field: the calibrated value, its 95 % interval (bootstrap over seeds), Table I.\n\n"
    )
    (out / "calibration.md").write_text(header + "```\n" + table + "\n```\n\n![Figs. 3-5](figs-3-5.png)\n")
    print(table)
    print(f"{figure}, {out / 'calibration.md'}, {request.table}, {request.report}")


if __name__ == "__main__":
    main()
