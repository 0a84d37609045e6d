"""The paper's vehicle-state experiment: particle SLAM with the paper's prior bias, all-paths
against specular, Monte Carlo over seeds, in three settings:

- ``paper``: the paper scenario, line of sight always free;
- ``los-blocked``: the world blocks the line of sight for steps 15-25 and the filter is not told
  (the honest default: its p_D of the BS stays that of the estimator configuration);
- ``los-blocked-known``: the same world and measurements, the filter told the blockage schedule
  (``known_los_blocked``, an oracle: p_D of the BS is 0 at those steps).

Both blocked settings see the same measurements and estimator streams, so their difference is the
oracle's alone.  The bound is the filter's posterior CRB with the true map and the world's LOS
schedule (:func:`slam5g.with_truth`), the same for both blocked settings.

A seed *diverges* when its position error exceeds 1 m at any step after the blockage ends
(k > 25); the criterion is applied to the ``paper`` setting too, on the same steps.

Writes ``vehicle.md`` (per setting and likelihood: the position MAE over the scored steps
k >= 3 and over the blocked steps with the worst seed, the mean bound over the blocked steps and
the diverged seeds; the other MAEs, NEES and times; the paired all-paths - specular and honest -
oracle differences with their 95 % intervals), ``vehicle-convergence.png`` (mean position error
over time with the bound) and ``vehicle-nees.png`` into ``--out``.  Trials run in ``--workers``
processes (in this process with ``--workers 1``).

    python examples/vehicle_state.py [--seeds 10] [--particles 2000] [--workers 2] [--steps 40]
        [--settings paper,los-blocked,los-blocked-known] [--out vehicle-out]
"""

from __future__ import annotations

import argparse
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import replace
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

import slam5g
from slam5g.metrics import FIRST_SCORED_STEP
from slam5g.model.simulate import SIMULATOR_STREAM
from slam5g.pipeline import ESTIMATOR_STREAM
from slam5g.report import interval

VARIANTS = ("all-paths", "specular")
SETTINGS = ("paper", "los-blocked", "los-blocked-known")
BLOCKED = (15, 25)  # inclusive steps without line of sight in the blocked settings
DIVERGED_M = 1.0  # [m] a seed diverges with a position error above this at some step k > BLOCKED[1]


def world(setting: str, steps: int | None) -> slam5g.Scenario:
    """The simulated world of a setting (the blockage is the world's, whatever the filter is told)."""
    scenario = slam5g.load_scenario("paper")
    if steps is not None:
        scenario = scenario.truncated(steps)
    if setting != "paper":
        scenario = replace(scenario, sensor=replace(scenario.sensor, los_blocked=(BLOCKED,)))
    return scenario


def estimator_config(setting: str, scenario: slam5g.Scenario) -> slam5g.EstimatorConfig:
    """What the filter assumes: the scenario's defaults, told the blockage only in the oracle setting."""
    if setting == "los-blocked-known":
        return replace(scenario.estimator, known_los_blocked=scenario.sensor.los_blocked)
    return scenario.estimator


def trial(job: tuple[str, int, str, int, int | None]) -> dict:
    setting, seed, variant, particles, steps = job
    start = time.perf_counter()
    scenario = world(setting, steps)
    estimator = estimator_config(setting, scenario)
    m = slam5g.simulate(scenario, slam5g.seed_stream(seed, SIMULATOR_STREAM))
    est = slam5g.filter_slam(
        m,
        estimator,
        slam5g.PmbmParams.from_config(estimator, variant),
        slam5g.ParticleParams(particles=particles),
        slam5g.seed_stream(seed, ESTIMATOR_STREAM[variant]),
    )
    est = slam5g.with_truth(est, m, scenario, estimator)
    met = slam5g.evaluate(est, f"{setting} seed {seed}")
    v = met["vehicle"]
    std = est.bound.vehicle_std
    row = {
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
    }
    print(
        f"{setting} seed {seed} {variant}: position MAE {v['position_mae']:.4f} m "
        f"({time.perf_counter() - start:.1f} s)",
        file=sys.stderr,
        flush=True,
    )
    return row


def blocked_slice(steps: int) -> slice | None:
    """The blocked steps within the first ``steps`` steps, as array indices (None: none there)."""
    a, b = BLOCKED
    return slice(a - 1, min(b, steps)) if a <= steps else None


def cell(x: float | None, digits: int = 4) -> str:
    return "—" if x is None or not np.isfinite(x) else f"{x:.{digits}f}"


def paired(a: list[float], b: list[float], digits: int = 4) -> str:
    """The paired difference a - b over seeds: mean ± the half-width of its 95 % t-interval."""
    mean, half = interval([x - y for x, y in zip(a, b, strict=True)])
    return f"{mean:+.{digits}f} ± {cell(half, digits)}"


def summarise(runs: list[dict]) -> dict:
    """The per-seed figures of one (setting, likelihood), seeds in order."""
    first = FIRST_SCORED_STEP - 1
    steps = len(runs[0]["position"])
    blocked = blocked_slice(steps)
    after = runs[0]["position"][BLOCKED[1] :].size > 0
    s = {
        "seeds": len(runs),
        "pos": [float(r["position"][first:].mean()) for r in runs],
        "head": float(np.mean([r["heading"][first:].mean() for r in runs])),
        "bias": float(np.mean([r["bias"][first:].mean() for r in runs])),
        "bound": float(np.sqrt(np.mean([np.mean(r["bound"][first:, 0] ** 2) for r in runs]))),
        "hbound": float(np.sqrt(np.mean([np.mean(r["bound"][first:, 1] ** 2) for r in runs]))),
        "good": float(np.mean([np.all(r["position"][first:] < 0.2) for r in runs])),
        "nees": float(np.nanmean([np.nanmean(r["nees"][first:]) for r in runs])),
        "time": float(np.median(np.concatenate([r["time"] for r in runs]))),
        "mapped": float(np.mean([r["mapped"] for r in runs])),
        "blocked": None,
        "diverged": None,
    }
    if blocked is not None:
        s["blocked"] = [float(r["position"][blocked].mean()) for r in runs]
        s["blocked_bound"] = float(np.mean([r["bound"][blocked, 0] for r in runs]))
        s["blocked_nees"] = float(np.nanmean([r["nees"][blocked] for r in runs]))
    if after:
        s["diverged"] = sum(bool(np.any(r["position"][BLOCKED[1] :] > DIVERGED_M)) for r in runs)
        s["after_worst"] = float(max(r["position"][BLOCKED[1] :].max() for r in runs))
    return s


def report(rows: list[dict], particles: int) -> str:
    settings = [s for s in SETTINGS if any(r["setting"] == s for r in rows)]
    steps = len(rows[0]["position"])
    a, b = BLOCKED
    span = f"{a}-{min(b, steps)}" if a <= steps else f"{a}-{b} (beyond step {steps})"
    summaries: dict[tuple[str, str], dict] = {}
    for setting in settings:
        for v in VARIANTS:
            runs = sorted(
                (r for r in rows if r["setting"] == setting and r["variant"] == v), key=lambda r: r["seed"]
            )
            if runs:
                summaries[setting, v] = summarise(runs)
    k = FIRST_SCORED_STEP
    lines = [
        f"# Vehicle state, particle SLAM ({particles} particles, {steps} steps)",
        "",
        f"Settings: `paper` (LOS free), `los-blocked` (the world blocks the LOS at steps {a}-{b}, the "
        "filter is not told), `los-blocked-known` (the same measurements, the filter told the "
        "schedule: an oracle).  The bound is the posterior CRB with the true map and the world's "
        f"LOS schedule.  A seed diverges when its position error exceeds {DIVERGED_M:g} m at some "
        f"step k > {b}.",
        "",
        "## Position",
        "",
        f"| setting | likelihood | seeds | position MAE, k >= {k} [m] | position bound RMS, k >= {k} [m] "
        f"| position MAE, steps {span} [m] | worst seed, steps {span} [m] | mean bound, steps {span} [m] "
        f"| worst error, k > {b} [m] | diverged seeds |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for (setting, v), s in summaries.items():
        blocked = s["blocked"]
        diverged = "—" if s["diverged"] is None else f"{s['diverged']} / {s['seeds']}"
        lines.append(
            f"| {setting} | {v} | {s['seeds']} | {np.mean(s['pos']):.4f} | {s['bound']:.4f} "
            f"| {cell(np.mean(blocked) if blocked else None)} | {cell(max(blocked) if blocked else None)} "
            f"| {cell(s.get('blocked_bound'))} | {cell(s.get('after_worst'))} | {diverged} |"
        )
    lines += [
        "",
        "## Other figures",
        "",
        f"| setting | likelihood | heading MAE [rad] | clock-bias MAE [m] | heading bound RMS [rad] "
        f"| err < 0.2 m at every k >= {k} | mean NEES, k >= {k} | mean NEES, steps {span} "
        "| s/step (median) | mapped |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for (setting, v), s in summaries.items():
        lines.append(
            f"| {setting} | {v} | {s['head']:.5f} | {s['bias']:.4f} | {s['hbound']:.6f} | {s['good']:.0%} "
            f"| {cell(s['nees'], 2)} | {cell(s.get('blocked_nees'), 2)} | {s['time']:.3f} "
            f"| {s['mapped']:.2f} |"
        )
    lines += ["", "## Paired differences (mean ± 95 % t-interval over seeds)", ""]
    for setting in settings:
        if (setting, "all-paths") in summaries and (setting, "specular") in summaries:
            ap, sp = summaries[setting, "all-paths"], summaries[setting, "specular"]
            line = (
                f"- {setting}, all-paths - specular: position MAE (k >= {k}) {paired(ap['pos'], sp['pos'])} m"
            )
            if ap["blocked"] and sp["blocked"]:
                line += f"; steps {span} {paired(ap['blocked'], sp['blocked'])} m"
            lines.append(line)
    for v in VARIANTS:
        honest, oracle = summaries.get(("los-blocked", v)), summaries.get(("los-blocked-known", v))
        if honest and oracle and honest["seeds"] == oracle["seeds"]:
            line = f"- {v}, honest - oracle (los-blocked - los-blocked-known): position MAE (k >= {k}) "
            line += f"{paired(honest['pos'], oracle['pos'])} m"
            if honest["blocked"] and oracle["blocked"]:
                line += f"; steps {span} {paired(honest['blocked'], oracle['blocked'])} m"
            lines.append(line)
    return "\n".join(lines) + "\n"


def plot(rows: list[dict], out: Path) -> None:
    settings = [s for s in SETTINGS if any(r["setting"] == s for r in rows)]
    for name, key, ylabel in (("convergence", "position", "position error [m]"), ("nees", "nees", "NEES")):
        fig, axes = plt.subplots(
            1, len(settings), figsize=(5.5 * len(settings), 3.8), sharey=True, squeeze=False
        )
        for ax, setting in zip(axes[0], settings, strict=True):
            for v, style in zip(VARIANTS, ("-", "--"), strict=True):
                runs = [r for r in rows if r["setting"] == setting and r["variant"] == v]
                if not runs:
                    continue
                curve = np.nanmean([r[key] for r in runs], axis=0)
                k = np.arange(1, len(curve) + 1)
                ax.semilogy(k, curve, style, label=v)
                if key == "position":
                    bound = np.mean([r["bound"][:, 0] for r in runs], axis=0)
                    ax.semilogy(k, bound, ":", color="k", label=f"bound, {v}")
            if setting != "paper":
                ax.axvspan(BLOCKED[0] - 0.5, BLOCKED[1] + 0.5, color="0.85", zorder=0, label="LOS blocked")
            if key == "nees":
                ax.axhline(4, color="k", lw=0.8, label="4 (consistent)")
            ax.set_title(setting)
            ax.set_xlabel("time step")
            ax.grid(alpha=0.3, which="both")
        axes[0, 0].set_ylabel(ylabel)
        axes[0, -1].legend(fontsize=8)
        fig.tight_layout()
        fig.savefig(out / f"vehicle-{name}.png", dpi=110)
        plt.close(fig)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seeds", type=int, default=10)
    parser.add_argument("--particles", type=int, default=2000)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--steps", type=int, default=None, help="the first STEPS steps only (default: all)")
    parser.add_argument("--settings", default=",".join(SETTINGS))
    parser.add_argument("--out", type=Path, default=Path("vehicle-out"))
    args = parser.parse_args()
    settings = args.settings.split(",")
    for s in settings:
        if s not in SETTINGS:
            parser.error(f"--settings: found {s!r}, expected some of {', '.join(SETTINGS)}")
    if args.seeds < 1:
        parser.error("--seeds: expected at least 1")
    jobs = [
        (s, seed, v, args.particles, args.steps)
        for s in settings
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
    text = report(rows, args.particles)
    (args.out / "vehicle.md").write_text(text)
    print(text)


if __name__ == "__main__":
    main()
