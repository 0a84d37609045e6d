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
from slam5g.phy.clusters import ClusterParams
from slam5g.phy.config import SPEED_OF_LIGHT, parse_phy, phy_config, phy_fingerprint
from slam5g.phy.crb import single_path_crb
from slam5g.phy.paths import LOS, SPECULAR
from slam5g.phy.simulate import estimator_record, phy_step

PAPER = load_scenario("paper")


@pytest.fixture(scope="module")
def first_step():
    with threadpool_limits(limits=1, user_api="blas"):
        return phy_step(
            PAPER, phy_config(PAPER), 1, np.asarray(PAPER.vehicle.initial_state), seed_stream(0, 0)
        )


def test_the_first_step_of_the_paper_scenario_has_clusters_of_every_source(first_step):
    """Seed 0, the table1 noise preset: every source is detected (labelled by energy) and no
    cluster is clutter; the BS and the smooth wall come as one cluster of one path each, and each
    rough wall's largest cluster has several paths.  The mode grouping splits rough walls at
    times (here MR:3 in two clusters and VR:2 in three: the calibration's 0.73 split clusters
    per step, docs/calibration.md §End to end)."""
    labels = Counter(first_step.labels)
    assert set(labels) == {"BS", "SM:0", "MR:1", "MR:3", "VR:2"}
    assert labels["BS"] == labels["SM:0"] == labels["MR:1"] == 1 and labels["MR:3"] + labels["VR:2"] == 5
    largest: dict[str, int] = {}
    for z, label in zip(first_step.clusters.z, first_step.labels, strict=True):
        largest[label] = max(largest.get(label, 0), len(z))
    assert largest["BS"] == largest["SM:0"] == 1 and min(largest[k] for k in ("MR:1", "MR:3", "VR:2")) >= 2
    for z in first_step.clusters.z:
        assert np.all(np.diff(z[:, 0]) >= 0)  # sorted by TOA: path 0 is z⁰


def test_a_step_meets_the_delay_floor_and_the_fermat_rule(first_step):
    """The first step with the defaults ``delay_crb`` 0.1 and ``fermat`` 3 (docs/phy.md
    §Estimator, §Clusters): every reported path's delay bound is at most 0.1 c/B, and no cluster
    whose strongest path holds half its power has a path more than 3 combined bounds before it."""
    from slam5g.phy.crb import delay_std, integrated_snr

    phy = phy_config(PAPER)
    done = first_step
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
    radio = phy_fingerprint(phy_config(PAPER), estimator_record())
    assert f"from radio {radio} (physical layer)" in capsys.readouterr().out
    data = read_measurements(m)
    assert len(data.steps) == 3 and data.truth is not None
    assert data.channel["kind"] == "phy" and parse_phy(data.channel["phy"], Place("m")) == phy_config(PAPER)
    assert data.channel["estimator"] == estimator_record()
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
    # the same radio with the estimator of before its options were recorded, or with other options:
    # the table was calibrated on another estimator's clusters
    document = json.loads(m.read_text())
    for estimator in (None, estimator_record(clustering=ClusterParams(linkage="single"))):
        document["channel"].pop("estimator", None)
        if estimator is not None:
            document["channel"]["estimator"] = estimator
        m.write_text(json.dumps(document))
        assert main([*argv[:-1], str(tmp_path / "again")]) == 0
        made = phy_fingerprint(phy_config(PAPER), estimator)
        assert f"these measurements come from phy:{made}" in capsys.readouterr().err


def test_a_phy_measurement_files_estimator_record_is_checked(tmp_path):
    """The ``channel.estimator`` block holds the two option tables, and a table channel has none."""
    from slam5g.model.measurements import parse_measurements

    document = {
        "format": "slam5g-measurements/1",
        "dt": 0.5,
        "base_station": [0.0, 0.0, 40.0],
        "steps": [{"k": 1, "clusters": []}],
        "channel": {"kind": "phy", "phy": {}, "estimator": {"estimation": {}}},
    }
    with pytest.raises(ValueError, match="m: channel, estimator, clustering: found nothing"):
        parse_measurements(document, "m")
    document["channel"] = {"kind": "table", "estimator": estimator_record()}
    with pytest.raises(ValueError, match=r"m: channel, estimator: .*no estimator record for the table"):
        parse_measurements(document, "m")
