"""Long reproductions of the issues' measured claims on the paper scenario (``pytest -m slow``).

Fixed seeds, so every number here is the one the closing notes report; a change that moves them
across the bars fails.  The examples print the full tables: ``examples/mapping_known_vehicle.py``
and ``examples/filter_vs_smoother.py``.  Each claim runs at two sizes: the full one, and a
CI-sized subset of its seeds (marked ``ci``; ``.ci/run`` runs ``pytest -m "slow and ci"``).
"""

import numpy as np
import pytest

from slam5g.backend.bound import cramer_rao
from slam5g.backend.filtering import filter_known_vehicle, filter_slam
from slam5g.backend.hypothesis import from_truth
from slam5g.backend.smoothing import GraphModel, smooth
from slam5g.catalog import load_scenario
from slam5g.frontend.params import PmbmParams
from slam5g.frontend.particles import ParticleParams
from slam5g.metrics import evaluate
from slam5g.model.simulate import SIMULATOR_STREAM, seed_stream, simulate
from slam5g.pipeline import ESTIMATOR_STREAM

pytestmark = pytest.mark.slow


def sizes(ci: int, full: int) -> pytest.MarkDecorator:
    """The number of seeds: ``ci`` in the CI-sized run, ``full`` in the full reproduction."""
    return pytest.mark.parametrize(
        "seeds", [pytest.param(ci, id="ci", marks=pytest.mark.ci), pytest.param(full, id="full")]
    )


PAPER = load_scenario("paper")


def _mapped(metrics: dict, label: str, step: int) -> bool:
    t = metrics["time_to_map"][label]
    return t is not None and t <= step


@sizes(ci=8, full=20)
def test_mapping_with_the_true_vehicle_reaches_the_papers_claims(seeds):
    """Issue 3, 20 seeds: VR and an MR surface by step 2, every surface by step 4 (bars 80 %),
    overall GOSPA of steps 10-40 at most 2 m, and the diffuse paths help the rough surfaces."""
    runs: dict[str, list[dict]] = {"all-paths": [], "specular": []}
    for seed in range(seeds):
        m = simulate(PAPER, seed_stream(seed, SIMULATOR_STREAM))
        for variant, out in runs.items():
            params = PmbmParams.from_config(PAPER.estimator, variant)
            estimate = filter_known_vehicle(m, params, m.truth.trajectory)
            out.append(evaluate(estimate, str(seed), truth=m.truth))
    labels = list(runs["all-paths"][0]["time_to_map"])
    mr = [lb for lb in labels if lb.startswith("MR")]
    early = [_mapped(r, "VR:2", 2) and any(_mapped(r, lb, 2) for lb in mr) for r in runs["all-paths"]]
    four = [all(_mapped(r, lb, 4) for lb in labels) for r in runs["all-paths"]]
    assert np.mean(early) >= 0.8 and np.mean(four) >= 0.8
    assert np.mean([np.mean(r["gospa"]["overall"][9:]) for r in runs["all-paths"]]) <= 2.0

    def mean_gospa(variant: str, t: str) -> float:
        return float(np.mean([np.mean(r["gospa"]["per_type"][t]) for r in runs[variant]]))

    for t in ("MR", "VR"):
        assert mean_gospa("all-paths", t) < mean_gospa("specular", t)
    assert mean_gospa("all-paths", "SM") <= mean_gospa("specular", "SM") + 0.2


@sizes(ci=4, full=10)
def test_the_smoother_refines_the_filter_and_reaches_the_bound(seeds):
    """Issue 5, 10 seeds, all-paths, 500 particles: the smoother's final position RMSE and final
    map GOSPA are better than the filter's on average; with the true associations its final RMSE
    is at most 1.5 times the bound's in every seed.  The CI-sized run (4 seeds) checks the RMSE
    and the bound only: the paired difference of the final GOSPA is within its Monte-Carlo noise
    on that few seeds (its interval over 20 seeds is in the README)."""
    model = GraphModel.from_config(PAPER.estimator, "all-paths")
    rows = []
    for seed in range(seeds):
        m = simulate(PAPER, seed_stream(seed, SIMULATOR_STREAM))
        filtered = filter_slam(
            m,
            PAPER.estimator,
            PmbmParams.from_config(PAPER.estimator),
            ParticleParams(particles=500),
            seed_stream(seed, ESTIMATOR_STREAM["all-paths"]),
        )
        hyps = filtered.filter_run.best
        smoothed = smooth(model, hyps[-1], None, m, marginals=False)
        true = smooth(
            model, from_truth(m, PAPER.likelihood, filtered.final.trajectory), None, m, marginals=False
        )
        std = cramer_rao(model, m).vehicle_std[2:, :2]
        bound_rmse = float(np.sqrt(np.mean(np.sum(std**2, axis=1))))
        rows.append(
            [
                evaluate(e, str(seed), truth=m.truth)["final"][key]
                for e in (filtered, smoothed)
                for key in ("position_rmse", "gospa_overall")
            ]
            + [evaluate(true, str(seed), truth=m.truth)["final"]["position_rmse"] / bound_rmse]
        )
    f_rmse, f_gospa, s_rmse, s_gospa, ratio = np.array(rows).T
    assert s_rmse.mean() < f_rmse.mean() and ratio.max() <= 1.5
    if seeds >= 10:  # the map's paired difference is within its noise on fewer seeds (the README)
        assert s_gospa.mean() < f_gospa.mean()
