"""The whole pipeline on ray-traced measurements (``pytest -m slow``; docs/raytrace.md §Commands)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from slam5g.catalog import load_likelihood_table, load_scenario
from slam5g.metrics import evaluate
from slam5g.phy.sionna_env import raytrace_available
from slam5g.pipeline import RunRequest, run_filter, simulate_measurements

AVAILABLE, REASON = raytrace_available()
pytestmark = [
    pytest.mark.slow,
    pytest.mark.ci,
    pytest.mark.skipif(not AVAILABLE, reason=f"the ray tracer is not available: {REASON}"),
]


def test_known_vehicle_mapping_of_the_traced_paper_scenario_finds_every_wall_and_type(tmp_path):
    """Seed 0, depth 1, the calibrated table, all paths: the PMBM map filter along the true
    trajectory maps all four walls, with their types, by step 10."""
    scenario = replace(load_scenario("paper").truncated(10), raytrace_table={"depth": 1, "samples": 20_000})
    m, _ = simulate_measurements(scenario, 0, "sionna")
    assert m.channel is not None and m.channel["kind"] == "sionna"
    request = RunRequest(
        scenario=scenario,
        scenario_label="paper",
        out=tmp_path,
        likelihoods=("all-paths",),
        known_vehicle=True,
        likelihood_table=load_likelihood_table("paper"),
    )
    metrics = evaluate(run_filter(request, m, "all-paths"), "known")
    assert all(t is not None and t <= 10 for t in metrics["time_to_map"].values()), metrics["time_to_map"]
    assert metrics["type_accuracy"] == 1.0


def test_calibration_steps_on_the_sionna_channel_are_those_simulate_makes():
    """``calibrate --channel sionna`` labels the same traced steps ``simulate --channel sionna``
    makes of the seed (docs/calibration.md §Runs): same clusters, paths and labels, to the bit
    (both pin BLAS to one thread, and the traced paths come in a canonical order)."""
    from slam5g.calibrate import labelled_steps

    scenario = replace(load_scenario("paper").truncated(2), raytrace_table={"samples": 20_000})
    m, _ = simulate_measurements(scenario, 3, "sionna")
    steps = labelled_steps(scenario, "sionna", 3, 0)
    assert len(steps) == 2
    for (step, _, _), want in zip(steps, m.steps, strict=True):
        assert [c.source for c in step.clusters] == [c.source for c in want.clusters]
        for got, expected in zip(step.clusters, want.clusters, strict=True):
            np.testing.assert_array_equal(got.paths, expected.paths)
