"""Hybrid smoother speed: one batch hybrid solve, and its growth with the number of landmarks.

1. The paper scenario: the filter (``--particles``) runs once per likelihood; its winning
   hypothesis of the whole run is solved ``--repeats`` times by the hybrid smoother (batch, with
   marginal covariances) and by the fixed-type smoother (batch LM with marginals), interleaved.
   Printed: the median times, their ratio and the hybrid solve's iterations.
2. Growth: the hypothesis of the true associations of ``paper`` (4 walls) and ``kim2020`` (4
   walls + 4 scatterers), keeping its first L landmarks, L = 1 … all; printed per L: the
   landmarks with a discrete type variable, the size of the joint type space, whether the types
   are eliminated jointly or (above the model's ``max_joint``) one landmark at a time, and the
   median hybrid and fixed-type times (docs/hybrid.md §Cost).

``--steps K`` runs the first K steps only; ``--out DIR`` writes the lines to ``DIR/hybrid.md``.

    python benchmarks/hybrid.py [--particles 500] [--seed 1] [--repeats 3] [--steps 40] [--out DIR]
"""

from __future__ import annotations

import argparse
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

import slam5g
from slam5g.backend.hybrid import HybridModel, solve, type_domain
from slam5g.backend.hypothesis import from_truth
from slam5g.backend.smoothing import batch
from slam5g.model.simulate import SIMULATOR_STREAM
from slam5g.pipeline import RunRequest, load_measurements, run_filter


def timed(model: HybridModel, hyp: slam5g.Hypothesis, m: slam5g.Measurements, repeats: int) -> tuple:
    """Median times [s] of the hybrid solve and of the fixed-type batch, interleaved, and the
    hybrid solve's iterations."""
    hybrid, fixed, iterations = [], [], 0
    for _ in range(repeats):
        t0 = time.perf_counter()
        iterations = solve(model, hyp, m).iterations
        hybrid.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        batch(model.graph, hyp, m)
        fixed.append(time.perf_counter() - t0)
    return float(np.median(hybrid)), float(np.median(fixed)), iterations


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--particles", type=int, default=500)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--steps", type=int, default=None, help="the first STEPS steps only (default: all)")
    parser.add_argument("--out", type=Path, default=None, help="also write the lines to OUT/hybrid.md")
    args = parser.parse_args()
    if args.repeats < 1:
        parser.error("--repeats: expected at least 1")
    lines: list[str] = []

    def say(line: str) -> None:
        print(line, flush=True)
        lines.append(line)

    scenario = slam5g.load_scenario("paper")
    request = RunRequest(
        scenario, "paper", Path("."), particles=args.particles, steps=args.steps, seed=args.seed
    )
    m = load_measurements(request)
    estimator = request.estimator_config
    say(
        f"paper, {len(m.steps)} steps, seed {args.seed}, "
        f"the filter's winning hypothesis ({args.particles} particles)"
    )
    for variant in ("all-paths", "specular"):
        est = run_filter(request, m, variant)
        hyp = est.filter_run.selected[0]
        model = HybridModel.from_config(estimator, variant)
        hybrid, fixed, iterations = timed(model, hyp, m, args.repeats)
        say(
            f"  {variant}: {len(hyp.tracks)} landmarks; hybrid batch {hybrid:.3f} s ({iterations} "
            f"iterations), fixed-type batch {fixed:.3f} s, ratio {hybrid / fixed:.1f}"
        )
    for name in ("paper", "kim2020"):
        world = slam5g.load_scenario(name)
        if args.steps is not None:
            world = world.truncated(args.steps)
        m = slam5g.simulate(world, slam5g.seed_stream(args.seed, SIMULATOR_STREAM))
        truth = from_truth(m, world.estimator.likelihood, m.truth.trajectory + 0.05)
        say(
            f"{name}, {world.steps} steps: the true associations' first L landmarks, "
            f"types {world.estimator.types}"
        )
        for variant in ("all-paths", "specular"):
            model = HybridModel.from_config(world.estimator, variant)
            for n in range(1, len(truth.tracks) + 1):
                hyp = replace(truth, tracks=truth.tracks[:n])
                sizes = [len(type_domain(model, t, m)[0]) for t in hyp.tracks]
                joint = int(np.prod(sizes))
                how = "jointly" if joint <= model.max_joint else "one at a time"
                hybrid, fixed, _ = timed(model, hyp, m, args.repeats)
                say(
                    f"  {variant} L={n} ({hyp.tracks[-1].label}): {sum(s > 1 for s in sizes)} discrete, "
                    f"{joint} joint types ({how}); hybrid {hybrid:.3f} s, fixed-type {fixed:.3f} s"
                )
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
        (args.out / "hybrid.md").write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
