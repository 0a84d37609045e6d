"""The whole pipeline on ray-traced measurements (``pytest -m slow``; docs/raytrace.md §Commands)."""

from __future__ import annotations

from dataclasses import replace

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
