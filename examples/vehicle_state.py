"""The paper's vehicle-state experiment: particle SLAM with the paper's prior bias, all-paths
against specular, Monte Carlo over seeds, on the paper scenario and on the paper scenario with
the line of sight blocked for steps 15-25.

Writes ``vehicle.md`` (MAE tables with the bound, the paired all-paths - specular difference with
its 95 % interval, the blocked-steps MAE), ``vehicle-convergence.png`` (mean errors over time
with the bound) and ``vehicle-nees.png`` into ``--out``.  Trials run in ``--workers`` processes.

    python examples/vehicle_state.py [--seeds 10] [--particles 2000] [--workers 2] [--out vehicle-out]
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
from scipy import stats
from slam5g.backend.filtering import filter_slam
from slam5g.frontend.params import PmbmParams
from slam5g.frontend.particles import ParticleParams
from slam5g.model.simulate import SIMULATOR_STREAM, seed_stream, simulate

from slam5g.catalog import load_scenario
from slam5g.metrics import evaluate
from slam5g.pipeline import ESTIMATOR_STREAM

VARIANTS = ("all-paths", "specular")
BLOCKED = (15, 25)


def scenario_for(setting: str):
    scenario = load_scenario("paper")
    if setting == "los-blocked":
        scenario = replace(scenario, sensor=replace(scenario.sensor, los_blocked=(BLOCKED,)))
    return scenario


def trial(args: tuple[str, int, str, int]) -> dict:
    setting, seed, variant, particles = args
    scenario = scenario_for(setting)
    m = simulate(scenario, seed_stream(seed, SIMULATOR_STREAM))
    est = filter_slam(
        m,
        scenario,
        PmbmParams.from_scenario(scenario, variant),
        ParticleParams(particles=particles),
        seed_stream(seed, ESTIMATOR_STREAM[variant]),
    )
    met = evaluate(est, f"{setting} seed {seed}")
    v = met["vehicle"]
    std = est.bound.vehicle_std
    return {
        "setting": setting,
        "seed": seed,
        "variant": variant,
        "position": np.array(v["position_error"]),
        "heading": np.array(v["heading_error"]),
        "bias": np.array(v["clock_bias_error"]),
        "nees": np.array([np.nan if x is None else x for x in v["nees"]]),
        "bound": np.column_stack([np.hypot(std[:, 0], std[:, 1]), std[:, 2], std[:, 3]]),
        "time": np.array(met["runtime"]["per_step_s"]),
        "mapped": sum(t is not None for t in met["time_to_map"].values()),
        "type_accuracy": met["type_accuracy"],
    }


def paired(a: np.ndarray, b: np.ndarray) -> str:
    d = a - b
    half = stats.t.ppf(0.975, len(d) - 1) * d.std(ddof=1) / np.sqrt(len(d)) if len(d) > 1 else np.nan
    return f"{d.mean():+.4f} [{d.mean() - half:+.4f}, {d.mean() + half:+.4f}]"


def report(rows: list[dict], particles: int) -> str:
    lines = [f"# Vehicle state, particle SLAM ({particles} particles)", ""]
    for setting in ("paper", "los-blocked"):
        sub = [r for r in rows if r["setting"] == setting]
        if not sub:
            continue
        seeds = sorted({r["seed"] for r in sub})
        lines += [
            f"## {setting} ({len(seeds)} seeds)",
            "",
            "| likelihood | position MAE [m] | heading MAE [rad] | clock-bias MAE [m] "
            "| position bound RMS [m] | heading bound RMS [rad] | err < 0.2 m at every k >= 3 "
            "| mean NEES | s/step (median) | mapped |",
            "|---|---|---|---|---|---|---|---|---|---|",
        ]
        mae = {}
        for v in VARIANTS:
            runs = sorted((r for r in sub if r["variant"] == v), key=lambda r: r["seed"])
            if not runs:
                continue
            pos = np.array([r["position"][2:].mean() for r in runs])
            mae[v] = pos
            head = np.mean([r["heading"][2:].mean() for r in runs])
            bias = np.mean([r["bias"][2:].mean() for r in runs])
            bound = np.sqrt(np.mean([np.mean(r["bound"][2:, 0] ** 2) for r in runs]))
            hbound = np.sqrt(np.mean([np.mean(r["bound"][2:, 1] ** 2) for r in runs]))
            good = np.mean([np.all(r["position"][2:] < 0.2) for r in runs])
            nees = np.nanmean([np.nanmean(r["nees"][2:]) for r in runs])
            t = np.median(np.concatenate([r["time"] for r in runs]))
            mapped = np.mean([r["mapped"] for r in runs])
            lines.append(
                f"| {v} | {pos.mean():.4f} | {head:.5f} | {bias:.4f} | {bound:.4f} | {hbound:.6f} | "
                f"{good:.0%} | {nees:.2f} | {t:.3f} | {mapped:.2f} |"
            )
        if len(mae) == 2:
            lines += [
                "",
                f"Paired all-paths - specular position MAE (k >= 3), mean [95 % interval]: "
                f"{paired(mae['all-paths'], mae['specular'])} m",
            ]
        if setting == "los-blocked":
            a, b = BLOCKED
            for v in VARIANTS:
                runs = sorted((r for r in sub if r["variant"] == v), key=lambda r: r["seed"])
                blocked = np.array([r["position"][a - 1 : b].mean() for r in runs])
                mae[f"{v}-blocked"] = blocked
                lines.append(
                    f"- {v}: position MAE over the blocked steps {a}-{b}: {blocked.mean():.4f} m "
                    f"(worst seed {blocked.max():.4f} m)"
                )
            lines.append(
                f"- paired all-paths - specular over the blocked steps: "
                f"{paired(mae['all-paths-blocked'], mae['specular-blocked'])} m"
            )
        lines.append("")
    return "\n".join(lines)


def plot(rows: list[dict], out: Path) -> None:
    for name, key, ylabel in (("convergence", "position", "position error [m]"), ("nees", "nees", "NEES")):
        fig, axes = plt.subplots(1, 2, figsize=(11, 3.8), sharey=True)
        for ax, setting in zip(axes, ("paper", "los-blocked"), strict=True):
            for v, style in zip(VARIANTS, ("-", "--"), strict=True):
                runs = [r for r in rows if r["setting"] == setting and r["variant"] == v]
                if not runs:
                    continue
                curve = np.nanmean([r[key] for r in runs], axis=0)
                ax.semilogy(np.arange(1, len(curve) + 1), curve, style, label=v)
                if key == "position":
                    bound = np.mean([r["bound"][:, 0] for r in runs], axis=0)
                    ax.semilogy(np.arange(1, len(curve) + 1), bound, ":", color="k", label=f"bound, {v}")
            if key == "nees":
                ax.axhline(4, color="k", lw=0.8, label="4 (consistent)")
            ax.set_title(setting)
            ax.set_xlabel("time step")
            ax.grid(alpha=0.3, which="both")
        axes[0].set_ylabel(ylabel)
        axes[0].legend(fontsize=8)
        fig.tight_layout()
        fig.savefig(out / f"vehicle-{name}.png", dpi=110)
        plt.close(fig)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seeds", type=int, default=10)
    parser.add_argument("--particles", type=int, default=2000)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--settings", default="paper,los-blocked")
    parser.add_argument("--out", type=Path, default=Path("vehicle-out"))
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    settings = args.settings.split(",")
    jobs = [(s, seed, v, args.particles) for s in settings for seed in range(args.seeds) for v in VARIANTS]
    with ProcessPoolExecutor(args.workers) as pool:
        rows = list(pool.map(trial, jobs))
    plot(rows, args.out)
    text = report(rows, args.particles)
    (args.out / "vehicle.md").write_text(text)
    print(text)


if __name__ == "__main__":
    main()
