"""Smoother speed: batch Levenberg–Marquardt of one 40-step hypothesis and iSAM2 per step.

The filter (``--particles``, all-paths) runs once on the paper scenario; its winning hypothesis
is then smoothed ``--repeats`` times.  Printed: the graph size, the median batch time without
and with marginal covariances, and the median and maximum iSAM2 time per step without
marginals, with the marginals' time per step beside it.

    python benchmarks/smoother.py [--particles 500] [--seed 1] [--repeats 5]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from slam5g.backend.filtering import filter_slam
from slam5g.backend.smoothing import GraphModel, batch, online
from slam5g.frontend.params import PmbmParams
from slam5g.frontend.particles import ParticleParams
from slam5g.model.simulate import SIMULATOR_STREAM, seed_stream, simulate

from slam5g.catalog import load_scenario
from slam5g.pipeline import ESTIMATOR_STREAM


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--particles", type=int, default=500)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    scenario = load_scenario("paper")
    m = simulate(scenario, seed_stream(args.seed, SIMULATOR_STREAM))
    for variant in ("all-paths", "specular"):
        est = filter_slam(
            m,
            scenario,
            PmbmParams.from_scenario(scenario, variant),
            ParticleParams(particles=args.particles),
            seed_stream(args.seed, ESTIMATOR_STREAM[variant]),
        )
        final = est.extra["hypotheses"][-1]
        model = GraphModel.from_scenario(scenario, variant)
        plain, with_marginals, online_steps, marginal_steps, rebuilds = [], [], [], [], 0
        for _ in range(args.repeats):
            t0 = time.perf_counter()
            _, _, _, info = batch(model, final, m, marginals=False)
            plain.append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            batch(model, final, m, marginals=True)
            with_marginals.append(time.perf_counter() - t0)
            steps, _ = online(model, est.extra["hypotheses"], m, marginals=False)
            online_steps += [s.time_s for s in steps]
            _, online_info = online(model, est.extra["hypotheses"], m, marginals=True)
            marginal_steps += online_info["marginal_s"]
            rebuilds = online_info["rebuilds"]
        print(
            f"{variant}: {info['factors']} factors, {len(final.tracks)} landmarks, "
            f"LM {info['iterations']} iterations"
        )
        print(
            f"  batch LM: median {np.median(plain):.3f} s; with marginals {np.median(with_marginals):.3f} s"
        )
        print(
            f"  iSAM2 per step: median {1e3 * np.median(online_steps):.1f} ms, "
            f"max {1e3 * np.max(online_steps):.1f} ms "
            f"({rebuilds} rebuilds); marginals per step: median {1e3 * np.median(marginal_steps):.1f} ms"
        )


if __name__ == "__main__":
    main()
