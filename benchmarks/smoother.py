"""Smoother speed: batch Levenberg–Marquardt of one hypothesis of the whole run and iSAM2 per step.

The filter (``--particles``) runs once per likelihood on the paper scenario; its winning hypothesis
is then smoothed ``--repeats`` times.  Printed: the graph size, the median batch time without
and with marginal covariances, and the median and maximum iSAM2 time per step without
marginals, with the marginals' time per step beside it.

``--steps K`` runs the first K steps only; ``--out DIR`` writes the lines to ``DIR/smoother.md``
too.

    python benchmarks/smoother.py [--particles 500] [--seed 1] [--repeats 5] [--steps 40] [--out DIR]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

import slam5g
from slam5g.backend.smoothing import batch, online
from slam5g.model.simulate import SIMULATOR_STREAM
from slam5g.pipeline import ESTIMATOR_STREAM


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--particles", type=int, default=500)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--steps", type=int, default=None, help="the first STEPS steps only (default: all)")
    parser.add_argument("--out", type=Path, default=None, help="also write the lines to OUT/smoother.md")
    args = parser.parse_args()
    if args.repeats < 1:
        parser.error("--repeats: expected at least 1")
    scenario = slam5g.load_scenario("paper")
    if args.steps is not None:
        scenario = scenario.truncated(args.steps)
    estimator = scenario.estimator
    m = slam5g.simulate(scenario, slam5g.seed_stream(args.seed, SIMULATOR_STREAM))
    lines = []
    for variant in ("all-paths", "specular"):
        est = slam5g.filter_slam(
            m,
            estimator,
            slam5g.PmbmParams.from_config(estimator, variant),
            slam5g.ParticleParams(particles=args.particles),
            slam5g.seed_stream(args.seed, ESTIMATOR_STREAM[variant]),
        )
        final = est.filter_run.selected[0]  # what ``slam5g run`` smooths (rank 1)
        per_step = list(est.filter_run.best)
        model = slam5g.GraphModel.from_config(estimator, variant)
        plain, with_marginals, online_steps, marginal_steps, rebuilds = [], [], [], [], 0
        for _ in range(args.repeats):
            t0 = time.perf_counter()
            _, _, _, run = batch(model, final, m, marginals=False)
            plain.append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            batch(model, final, m, marginals=True)
            with_marginals.append(time.perf_counter() - t0)
            steps, _, _ = online(model, per_step, m, marginals=False)
            online_steps += [s.time_s for s in steps]
            _, rebuilds, marginal_s = online(model, per_step, m, marginals=True)
            marginal_steps += marginal_s
        block = [
            f"{variant}: {run.factors} factors, {len(final.tracks)} landmarks, "
            f"LM {run.iterations} iterations",
            f"  batch LM: median {np.median(plain):.3f} s; with marginals {np.median(with_marginals):.3f} s",
            f"  iSAM2 per step: median {1e3 * np.median(online_steps):.1f} ms, "
            f"max {1e3 * np.max(online_steps):.1f} ms "
            f"({rebuilds} rebuilds); marginals per step: median {1e3 * np.median(marginal_steps):.1f} ms",
        ]
        print("\n".join(block), flush=True)
        lines += block
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
        (args.out / "smoother.md").write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
