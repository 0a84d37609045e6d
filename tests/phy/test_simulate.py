"""Measurements through the physical layer: the paper scenario's first step, and the command
line from a simulated file to the estimators (docs/phy.md §Measurements)."""

from __future__ import annotations

import json
from collections import Counter

import numpy as np
import pytest
from threadpoolctl import threadpool_limits

from slam5g.catalog import load_scenario
from slam5g.cli import main
from slam5g.model.channel import channel
from slam5g.model.fields import Place
from slam5g.model.geometry import wrap_channel
from slam5g.model.measurements import parse_source, read_measurements
from slam5g.model.simulate import seed_stream
from slam5g.phy.config import SPEED_OF_LIGHT, parse_phy, phy_config, phy_fingerprint
from slam5g.phy.crb import single_path_crb
from slam5g.phy.paths import LOS, SPECULAR
from slam5g.phy.simulate import phy_step

PAPER = load_scenario("paper")


@pytest.fixture(scope="module")
def first_step():
    with threadpool_limits(limits=1, user_api="blas"):
        return phy_step(
            PAPER, phy_config(PAPER), 1, np.asarray(PAPER.vehicle.initial_state), seed_stream(0, 0)
        )


def test_the_first_step_of_the_paper_scenario_has_a_cluster_per_source(first_step):
    """Seed 0, the table1 noise preset: one cluster for the BS and for each of the four walls,
    labelled by energy; the BS and the smooth wall give one path each, the rough walls several."""
    labels = Counter(first_step.labels)
    assert labels == Counter({"BS": 1, "SM:0": 1, "MR:1": 1, "MR:3": 1, "VR:2": 1})
    size = dict(zip(first_step.labels, (len(z) for z in first_step.clusters.z), strict=True))
    assert size["BS"] == size["SM:0"] == 1 and min(size["MR:1"], size["MR:3"], size["VR:2"]) >= 2
    for z in first_step.clusters.z:
        assert np.all(np.diff(z[:, 0]) >= 0)  # sorted by TOA: path 0 is z⁰


def test_a_step_with_the_delay_floor_and_the_fermat_rule_meets_both_rules():
    """The first step with ``delay_crb`` 0.1 and ``fermat`` 3 (docs/phy.md §Estimator,
    §Clusters): every reported path's delay bound is at most 0.1 c/B, and no cluster whose
    strongest path holds half its power has a path more than 3 combined bounds before that one."""
    from slam5g.phy.clusters import ClusterParams
    from slam5g.phy.crb import delay_std, integrated_snr
    from slam5g.phy.estimator import EspritParams

    phy = phy_config(PAPER)
    state = np.asarray(PAPER.vehicle.initial_state)
    with threadpool_limits(limits=1, user_api="blas"):
        done = phy_step(
            PAPER,
            phy,
            1,
            state,
            seed_stream(0, 0),
            clustering=ClusterParams(fermat=3.0),
            estimation=EspritParams(delay_crb=0.1),
        )
    est = done.estimated
    std = delay_std(phy, integrated_snr(phy, est.gain))
    assert len(est) >= 5 and np.all(std <= 0.1 * SPEED_OF_LIGHT / phy.bandwidth)
    power = np.abs(est.gain) ** 2
    for rows in done.clusters.index:
        s = rows[np.argmax(power[rows])]
        if power[s] >= 0.5 * power[rows].sum():
            assert np.all(est.toa[rows] >= est.toa[s] - 3.0 * np.hypot(std[rows], std[s]))


def test_first_paths_against_the_model(first_step):
    """The single-path sources (BS, SM) within 3 standard deviations of h in every component,
    the standard deviation being Table I's or, where larger, the path's single-path CRB: under the
    table1 preset the LOS angle bound is 1.7-2.7 times Table I's 1e-4 rad, which no unbiased
    estimator can beat (docs/phy.md §Against Table I).  A rough wall's first path lies within
    half a delay resolution cell c / (2B) before its specular delay (unresolved diffuse paths
    pull the estimate) and less than a cluster's delay extent behind it (VR reflects nothing
    specularly, R = 0: its first detected path is diffuse)."""
    phy = phy_config(PAPER)
    half_cell = 0.5 * SPEED_OF_LIGHT / phy.bandwidth
    state = np.asarray(PAPER.vehicle.initial_state)
    landmarks = PAPER.landmarks()
    paths = first_step.paths
    for z, label in zip(first_step.clusters.z, first_step.labels, strict=True):
        kind, j = parse_source(label)
        x = PAPER.bs if kind == "BS" else landmarks[j][1]
        row = PAPER.likelihood[kind]
        h, _, _ = channel(kind, x, state, PAPER.bs)
        if kind in ("BS", "SM"):
            own = (paths.kind == LOS) if kind == "BS" else (paths.kind == SPECULAR) & (paths.source == j)
            (i,) = np.flatnonzero(own)
            bound = single_path_crb(
                phy, paths.gain[i], paths.aoa_az[i], paths.aoa_el[i], paths.aod_az[i], paths.aod_el[i]
            ).std_z
            r = wrap_channel(z[0] - h - row.bias) / np.maximum(row.std, bound)
            assert np.all(np.abs(r) <= 3), (label, r)
        else:
            assert -half_cell <= z[0, 0] - h[0] <= 60.0


def test_a_phy_measurement_file_runs_end_to_end(tmp_path, capsys):
    m = tmp_path / "m.json"
    assert main(["simulate", "paper", "--channel", "phy", "--steps", "3", "--out", str(m)]) == 0
    assert main(["check", str(m)]) == 0
    assert f"from radio {phy_fingerprint(phy_config(PAPER))} (physical layer)" in capsys.readouterr().out
    data = read_measurements(m)
    assert len(data.steps) == 3 and data.truth is not None
    assert data.channel["kind"] == "phy" and parse_phy(data.channel["phy"], Place("m")) == phy_config(PAPER)
    assert all(c.source is not None for s in data.steps for c in s.clusters)
    out = tmp_path / "out"
    argv = [
        "run",
        "--measurements",
        str(m),
        "--particles",
        "30",
        "--likelihood",
        "all-paths",
        "--likelihood-table",
        "paper",  # calibrated on this radio: no warning
        "--out",
        str(out),
    ]
    capsys.readouterr()
    assert main(argv) == 0
    assert "warning" not in capsys.readouterr().err
    metrics = json.loads((out / "metrics.json").read_text())["results"]
    assert {r["backend"] for r in metrics} == {"filter", "smoother"}
    assert metrics[0]["vehicle"]["position_mae"] < 0.5
