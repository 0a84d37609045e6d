"""Filter against smoother against the bound, Monte Carlo over seeds on the paper scenario.

Per seed and likelihood: particle SLAM (``--particles``), the GTSAM smoothing of its winning
hypothesis, and the smoothing of the true associations (the source labels) — the last one
measured against the Cramér–Rao bound of the batch problem.  Writes ``filter-vs-smoother.md``
(per-seed and mean tables) and ``filter-vs-smoother.png`` (final position error over time,
mean over seeds) into ``--out``.

``--truth-process-noise`` draws the true trajectory with the process noise the estimators assume
(the paper's truth has none): the control experiment in which the smoother is the efficient
estimator of the data, to read its per-seed wins against.

``--steps K`` runs the first K steps only; trials run in ``--workers`` processes (in this process
with ``--workers 1``).

    python examples/filter_vs_smoother.py [--seeds 10] [--particles 500] [--workers 2] [--steps 40]
        [--truth-process-noise] [--out fvs-out]
"""

from __future__ import annotations

import argparse
from concurrent.futures import ProcessPoolExecutor
from dataclasses import replace
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

import slam5g
from slam5g.backend.hypothesis import from_truth
from slam5g.model.simulate import SIMULATOR_STREAM
from slam5g.pipeline import ESTIMATOR_STREAM, smoother_bound
from slam5g.report import interval

VARIANTS = ("all-paths", "specular")
RUNS = ("filter", "smoother", "smoother, true associations")


def trial(args: tuple[int, str, int, bool, int | None]) -> dict:
    seed, variant, particles, truth_noise, steps = args
    scenario = slam5g.load_scenario("paper")
    if steps is not None:
        scenario = scenario.truncated(steps)
    scenario = replace(scenario, vehicle=replace(scenario.vehicle, truth_process_noise=truth_noise))
    estimator = scenario.estimator
    m = slam5g.simulate(scenario, slam5g.seed_stream(seed, SIMULATOR_STREAM))
    filtered = slam5g.filter_slam(
        m,
        estimator,
        slam5g.PmbmParams.from_config(estimator, variant),
        slam5g.ParticleParams(particles=particles),
        slam5g.seed_stream(seed, ESTIMATOR_STREAM[variant]),
    )
    model = slam5g.GraphModel.from_config(estimator, variant)
    smoothed = slam5g.smooth(model, filtered.filter_run.selected[0], filtered.filter_run.best, m)
    true_hyp = from_truth(m, estimator.likelihood, filtered.final.trajectory)
    truth_smoothed = slam5g.smooth(model, true_hyp, None, m)
    out = {"seed": seed, "variant": variant}
    for name, est in zip(RUNS, (filtered, smoothed, truth_smoothed), strict=True):
        met = slam5g.evaluate(est, name, truth=m.truth)
        err = np.linalg.norm(est.final.trajectory[:, :3] - m.truth.trajectory[:, :3], axis=1)
        out[name] = {
            "final_rmse": met["final"]["position_rmse"],
            "final_gospa": met["final"]["gospa_overall"],
            "online_rmse": met["vehicle"]["position_rmse"],
            "error": err,
            "time": sum(met["runtime"]["per_step_s"]),
            "total": est.runtime.total_s,
        }
    std = smoother_bound(model, m).vehicle_std  # the batch bound: the same for every hypothesis
    out["bound_rmse"] = float(np.sqrt(np.mean(std[2:, 0] ** 2 + std[2:, 1] ** 2)))
    out["bound"] = np.hypot(std[:, 0], std[:, 1])
    return out


def report(rows: list[dict], particles: int, truth_noise: bool) -> str:
    truth = "with" if truth_noise else "without"
    lines = [
        f"# Filter vs smoother vs bound: paper scenario, {particles} particles, truth {truth} process noise",
        "",
    ]
    for variant in VARIANTS:
        sub = sorted((r for r in rows if r["variant"] == variant), key=lambda r: r["seed"])
        if not sub:
            continue
        lines += [
            f"## {variant}",
            "",
            "| seed | filter final RMSE [m] | smoother final RMSE [m] | smoother, true assoc. [m] "
            "| bound RMSE [m] "
            "| filter final GOSPA [m] | smoother final GOSPA [m] |",
            "|---|---|---|---|---|---|---|",
        ]
        for r in sub:
            f, s, t = (r[n] for n in RUNS)
            lines.append(
                f"| {r['seed']} | {f['final_rmse']:.4f} | {s['final_rmse']:.4f} | {t['final_rmse']:.4f} "
                f"| {r['bound_rmse']:.4f} | {f['final_gospa']:.3f} | {s['final_gospa']:.3f} |"
            )

        def mean(run: str, key: str, sub: list[dict] = sub) -> float:
            return float(np.mean([r[run][key] for r in sub]))

        bound = float(np.mean([r["bound_rmse"] for r in sub]))
        lines.append(
            f"| mean | {mean('filter', 'final_rmse'):.4f} | {mean('smoother', 'final_rmse'):.4f} "
            f"| {mean(RUNS[2], 'final_rmse'):.4f} | {bound:.4f} | {mean('filter', 'final_gospa'):.3f} "
            f"| {mean('smoother', 'final_gospa'):.3f} |"
        )
        no_worse = np.mean(
            [
                r["smoother"]["final_rmse"] <= r["filter"]["final_rmse"]
                and r["smoother"]["final_gospa"] <= r["filter"]["final_gospa"]
                for r in sub
            ]
        )
        ratio = np.array([r[RUNS[2]]["final_rmse"] / r["bound_rmse"] for r in sub])
        paired = {
            key: interval([r["smoother"][key] - r["filter"][key] for r in sub])
            for key in ("final_rmse", "final_gospa")
        }
        lines += [
            "",
            f"- smoother no worse than the filter in final RMSE and final GOSPA in {no_worse:.0%} "
            "of the seeds",
            "- paired smoother − filter (mean ± 95 % t-interval): final RMSE "
            f"{paired['final_rmse'][0]:+.4f} ± {paired['final_rmse'][1]:.4f} m, final GOSPA "
            f"{paired['final_gospa'][0]:+.3f} ± {paired['final_gospa'][1]:.3f} m",
            f"- smoother with the true associations: final RMSE / bound RMSE mean {ratio.mean():.2f}, "
            f"max {ratio.max():.2f}",
            f"- time per run: filter {mean('filter', 'total'):.2f} s, "
            f"smoother {mean('smoother', 'total'):.2f} s "
            f"(iSAM2 steps {mean('smoother', 'time'):.3f} s)",
            "",
        ]
    return "\n".join(lines)


def plot(rows: list[dict], out: Path) -> None:
    fig, axes = plt.subplots(1, len(VARIANTS), figsize=(11, 3.8), sharey=True)
    for ax, variant in zip(axes, VARIANTS, strict=True):
        sub = [r for r in rows if r["variant"] == variant]
        for name, style in zip(RUNS, ("-", "--", "-."), strict=True):
            curve = np.mean([r[name]["error"] for r in sub], axis=0)
            ax.semilogy(np.arange(1, len(curve) + 1), curve, style, label=name)
        bound = np.mean([r["bound"] for r in sub], axis=0)
        ax.semilogy(np.arange(1, len(bound) + 1), bound, ":", color="k", label="batch bound")
        ax.set_title(variant)
        ax.set_xlabel("time step")
        ax.grid(alpha=0.3, which="both")
    axes[0].set_ylabel("final position error [m] (mean over seeds)")
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "filter-vs-smoother.png", dpi=110)
    plt.close(fig)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seeds", type=int, default=10)
    parser.add_argument("--particles", type=int, default=500)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--steps", type=int, default=None, help="the first STEPS steps only (default: all)")
    parser.add_argument("--truth-process-noise", action="store_true")
    parser.add_argument("--out", type=Path, default=Path("fvs-out"))
    args = parser.parse_args()
    if args.seeds < 1:
        parser.error("--seeds: expected at least 1")
    jobs = [
        (seed, v, args.particles, args.truth_process_noise, args.steps)
        for seed in range(args.seeds)
        for v in VARIANTS
    ]
    if args.workers > 1:
        with ProcessPoolExecutor(args.workers) as pool:
            rows = list(pool.map(trial, jobs))
    else:
        rows = [trial(job) for job in jobs]
    args.out.mkdir(parents=True, exist_ok=True)
    plot(rows, args.out)
    text = report(rows, args.particles, args.truth_process_noise)
    (args.out / "filter-vs-smoother.md").write_text(text)
    print(text)


if __name__ == "__main__":
    main()
