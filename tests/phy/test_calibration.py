"""Calibration: the fits against known distributions, the bootstrap's coverage, the Table I round
trip, the command (resume, provenance, validation), and the physical layer's table
(docs/calibration.md)."""

from __future__ import annotations

import json
import math
from dataclasses import replace

import numpy as np
import pytest

from slam5g.calibrate import CalibrationRun, calibrate, labelled_steps, scenario_types, table_document
from slam5g.catalog import load_scenario
from slam5g.cli import main
from slam5g.model.fields import FormatError
from slam5g.model.likelihood import TABLE_I, FragmentModel
from slam5g.model.likelihood_file import Provenance, read_likelihood
from slam5g.phy.fit import bootstrap_intervals, fit_diffuse, fit_first_path, fit_fragments, fit_size
from slam5g.phy.statistics import FragmentRecords, RunRecords, TypeRecords, run_records
from slam5g.sweep import TRIALS

PAPER = load_scenario("paper")
PROVENANCE = Provenance("paper", "table", "0:10", 0, None, "r.json", "0.1.0")


def test_the_size_fit_recovers_a_geometric_and_rejects_what_is_not_one():
    rng = np.random.default_rng(1)
    size = 3 + rng.geometric(0.35, 4000) - 1
    fit = fit_size(size)
    assert fit.min_paths == 3 and fit.below == 0.0 and fit.maximum == size.max()
    assert abs(fit.geometric_p - 0.35) < 3 * fit.se and fit.se == pytest.approx(
        0.35 * math.sqrt(0.65 / 4000), rel=0.05
    )
    assert fit.p_value > 0.001 and fit.dof >= 3
    # the 1 % floor: a stray one-path cluster in 300 does not set min_paths
    fit = fit_size(np.r_[1, size[:299]])
    assert fit.min_paths == 3 and fit.below == pytest.approx(1 / 300)
    # a Poisson is not a geometric: the χ² says so
    assert fit_size(2 + rng.poisson(3.0, 4000)).p_value < 1e-6
    # one-path clusters only: p = 1 exactly, nothing to test
    one = fit_size(np.ones(50, dtype=int))
    assert (one.min_paths, one.geometric_p, one.se, one.dof, one.multipath) == (1, 1.0, 0.0, 0, 0.0)


def test_the_gaussian_fits_recover_their_parameters():
    rng = np.random.default_rng(2)
    bias = np.array([0.3, -0.01, 0.02, 0.0, 0.005])
    std = np.array([0.2, 0.01, 0.03, 0.02, 0.004])
    r = bias + std * rng.normal(size=(3000, 5))
    fit = fit_first_path(r)
    assert np.all(np.abs(fit.bias - bias) < 3 * fit.bias_se)
    assert np.all(np.abs(fit.std - std) < 3 * fit.std_se)
    np.testing.assert_allclose(fit.robust_std, std, rtol=0.08)
    np.testing.assert_allclose(np.sqrt(np.diag(fit.covariance)), fit.std)
    d = rng.normal(-0.2, 0.7, 3000)
    diffuse = fit_diffuse(d)
    assert abs(diffuse.mean + 0.2) < 3 * diffuse.mean_se and abs(diffuse.std - 0.7) < 3 * diffuse.std_se
    assert diffuse.ks < 0.03 and abs(diffuse.skewness) < 0.15
    skewed = fit_diffuse(rng.exponential(0.5, 3000))
    assert skewed.ks > 0.1 and skewed.skewness > 1.5


# a resample that draws the stray cluster's run twice has two equal d̂ (scipy's skewness warns)
@pytest.mark.filterwarnings("ignore:Precision loss:RuntimeWarning")
def test_a_one_path_type_with_one_stray_two_path_cluster_calibrates():
    """An SM with one two-path cluster among one-path ones has one d̂: no Gaussian to fit, so its
    row is one-path (docs/calibration.md §Fits), as is the BS's with a stray two-path cluster (the
    BS records no d̂); the size fit still reports p̂ = C / (C + 1).  The MR row keeps its d̂."""
    rng = np.random.default_rng(4)

    def run(sm_size: list[int]) -> RunRecords:
        n = len(sm_size)
        first = 0.01 * rng.normal(size=(n, 5))
        sm = np.asarray(sm_size, dtype=np.int64)
        bs = np.r_[2, np.ones(n - 1, dtype=np.int64)]
        mr = np.full(n, 3, dtype=np.int64)
        return RunRecords(
            {
                "BS": TypeRecords(bs, first, np.zeros(0), n, n),
                "SM": TypeRecords(sm, first, rng.normal(size=int((sm - 1).sum())), n, n),
                "MR": TypeRecords(mr, first, rng.normal(0.4, 0.3, 2 * n), n, n),
            },
            n,
            0,
            0,
        )

    runs = [run([1, 1, 2, 1, 1]), run([1] * 5), run([1] * 5)]
    result = calibrate(runs, 20, np.random.default_rng(0), ("BS", "SM", "MR"))
    sm = result.fits["SM"]
    assert sm.diffuse is None and sm.size.min_paths == 1 and sm.size.geometric_p == pytest.approx(15 / 16)
    for kind in ("BS", "SM"):
        row = result.model[kind]
        assert (row.min_paths, row.geometric_p, row.diffuse_mean, row.diffuse_std) == (1, 1.0, None, None)
    assert result.model["MR"].min_paths == 3 and result.fits["MR"].diffuse.count == 30
    assert all(math.isfinite(v) for v in result.intervals["SM"]["first_path_std.toa"])
    # a type whose floor is two paths has at least two d̂; without a diffuse fit its row is refused
    with pytest.raises(ValueError, match="needs a diffuse fit"):
        replace(result.fits["MR"], diffuse=None).row()


def _run(rng, effect_std: float, n: int = 15) -> RunRecords:
    """A run whose records share a run effect (as consecutive steps of one trajectory do)."""
    mean = 1.0 + effect_std * rng.normal()
    first = np.zeros((n, 5))
    first[:, 0] = mean + 0.5 * rng.normal(size=n)
    records = TypeRecords(np.ones(n, dtype=np.int64), first, np.zeros(0), n, n)
    return RunRecords({"BS": records}, n, 0, 0)


def test_a_bootstrap_over_runs_covers_the_truth_at_its_nominal_rate():
    """Runs with a run effect: resampling whole runs gives 95 % intervals that cover the true
    mean (1.0) at about 95 %; resampling the pooled records as if independent would not (the
    effect's std 0.3 dominates the 0.5 / sqrt(15) within a run)."""
    rng = np.random.default_rng(3)

    def bias(sample: RunRecords) -> dict[str, float]:
        return {"bias": float(sample.types["BS"].first[:, 0].mean())}

    covered = naive = 0
    trials = 150
    for _ in range(trials):
        runs = [_run(rng, 0.3) for _ in range(25)]
        lo, hi = bootstrap_intervals(runs, bias, 150, rng)["bias"]
        covered += lo <= 1.0 <= hi
        pooled = np.concatenate([r.types["BS"].first[:, 0] for r in runs])
        se = pooled.std(ddof=1) / math.sqrt(len(pooled))
        naive += abs(pooled.mean() - 1.0) <= 1.96 * se
    assert 0.88 <= covered / trials <= 0.99
    assert naive / trials < 0.75


def test_the_table_i_generator_comes_back_through_the_fit():
    """The round trip without physics (≥ 400 clusters per type): every Table I field within 3
    standard errors, p_D and the clutter rate as simulated."""
    runs = [run_records(PAPER, labelled_steps(PAPER, "table", seed, 0)) for seed in range(20)]
    result = calibrate(runs, 20, np.random.default_rng(0), scenario_types(PAPER))
    for kind, fit in result.fits.items():
        row = TABLE_I[kind]
        assert fit.size.count >= 400 and fit.size.min_paths == row.min_paths, kind
        assert abs(fit.size.geometric_p - row.geometric_p) <= 3 * fit.size.se + 1e-12, kind
        assert np.all(np.abs(fit.first.bias - row.bias) <= 3 * fit.first.bias_se), kind
        assert np.all(np.abs(fit.first.std - row.std) <= 3 * fit.first.std_se), kind
        if row.multipath:
            assert abs(fit.diffuse.mean - row.diffuse_mean) <= 3 * fit.diffuse.mean_se, kind
            assert abs(fit.diffuse.std - row.diffuse_std) <= 3 * fit.diffuse.std_se, kind
        n = fit.visible
        assert abs(fit.detection - 0.9) <= 3 * math.sqrt(0.09 / n), kind
    assert abs(result.clutter_rate - 1.0) <= 3 * math.sqrt(1.0 / result.steps)
    assert result.split_rate == 0.0


def test_records_count_splits_and_refuse_unlabelled_or_invisible_clusters():
    (step, state, _), *_ = labelled_steps(PAPER, "table", 0, 0)

    from slam5g.model.measurements import Cluster

    mr = next(c for c in step.clusters if c.source and c.source.startswith("MR"))
    split = replace(step, clusters=(*step.clusters, Cluster(mr.paths[:1], mr.source)))
    records = run_records(PAPER, [(split, state)])
    assert records.splits == 1 and len(records.types["MR"].size) == sum(
        c.source.startswith("MR") for c in step.clusters
    )
    # a cluster that merges sources is counted, and left out of the fits
    flags = [c is not mr for c in step.clusters]
    merged = run_records(PAPER, [(step, state, flags)])
    assert (
        merged.types["MR"].merged == 1 and len(merged.types["MR"].size) == len(records.types["MR"].size) - 1
    )
    assert merged.types["MR"].detected == records.types["MR"].detected
    with pytest.raises(ValueError, match="without a source label"):
        run_records(PAPER, [(replace(step, clusters=(Cluster(mr.paths, None),)), state)])
    far = np.array([0.0, 150.0, 0.0, 0.0, 22.22, 0.3, 300.0])  # beyond the MR wall at y = 100
    with pytest.raises(ValueError, match="not visible then"):
        run_records(PAPER, [(replace(step, clusters=(Cluster(mr.paths, "MR:1"),)), far)])


def test_records_keep_multipath_splits_and_clutter_as_fragments():
    """An MR source's record (a cluster of ≥ 4 paths), a 3-path split of it, a one-path split, a
    4-path clutter cluster and a one-path clutter cluster: the 3- and 4-path false clusters are
    the fragments, with their sizes, first TOAs and excess delays."""
    (step, state, _), *_ = labelled_steps(PAPER, "table", 0, 0)

    from slam5g.model.measurements import Cluster

    mr = next(c for c in step.clusters if c.source and c.source.startswith("MR"))
    z0 = mr.paths[0]
    record = z0 + np.outer(np.arange(max(len(mr.paths), 4)), [1.0, 0, 0, 0, 0])
    piece = z0 + np.outer([0.5, 1.0, 4.0], [1.0, 0, 0, 0, 0])
    clutter = np.zeros((4, 5))
    clutter[:, 0] = [100.0, 102.0, 107.0, 111.0]
    clusters = (
        *[c for c in step.clusters if c is not mr],
        Cluster(record, mr.source),
        Cluster(piece, mr.source),
        Cluster(z0[None] + [0.2, 0, 0, 0, 0], mr.source),
        Cluster(clutter, "clutter"),
        Cluster(clutter[:1], "clutter"),
    )
    records = run_records(PAPER, [(replace(step, clusters=clusters), state)])
    f = records.fragments
    assert records.splits == 2 and records.clutter == sum(c.source == "clutter" for c in clusters)
    assert sorted(f.size.tolist()) == [3, 4]
    np.testing.assert_allclose(sorted(f.first_toa), sorted([100.0, piece[0, 0]]))
    np.testing.assert_allclose(sorted(f.excess), [0.5, 2.0, 3.5, 7.0, 11.0])
    assert len(records.types["MR"].size) == sum(c.source.startswith("MR") for c in step.clusters)
    back = RunRecords.from_dict(json.loads(json.dumps(records.to_dict())))
    np.testing.assert_array_equal(back.fragments.excess, f.excess)
    # the 3-path split is a fragment of an MR landmark (the one-path split is not)
    assert records.types["MR"].fragments == back.types["MR"].fragments == 1
    assert records.types["VR"].fragments == 0
    visible = records.types["MR"].visible
    fit = fit_fragments(f, records.steps, {"MR": records.types["MR"], "VR": records.types["VR"]})
    assert fit.landmark_rate == (("MR", 1 / visible), ("VR", 0.0))
    assert fit.model.landmark_rate == (("MR", 1 / visible),)  # a rate of 0 is left out of the row


def test_the_fragment_fit_recovers_its_laws():
    """λ̂_f within 3 standard errors of the simulated rate, p̂ and μ̂_e within 3 % (4000 steps),
    the TOA box around the simulated one, and no row without fragments."""
    model = FragmentModel(rate=0.6, geometric_p=0.25, excess_delay_mean=9.0, toa_range=(120.0, 480.0))
    rng = np.random.default_rng(5)
    clusters = [z for _ in range(4000) for z in model.sample(rng)]
    fit = fit_fragments(FragmentRecords.of(clusters), 4000)
    assert abs(fit.rate - 0.6) <= 3 * fit.rate_se and fit.rate_se == pytest.approx(
        math.sqrt(0.6 / 4000), rel=0.05
    )
    assert fit.geometric_p == pytest.approx(0.25, rel=0.03)
    assert fit.excess_delay_mean == pytest.approx(9.0, rel=0.03) and fit.ks < 0.02
    assert fit.p_value > 0.001
    low, high = fit.toa_range
    assert 120.0 - 1.0 < low < 120.0 and 480.0 < high < 480.0 + 1.0
    assert fit.model == FragmentModel(fit.rate, fit.geometric_p, fit.excess_delay_mean, fit.toa_range)
    none = fit_fragments(FragmentRecords(), 10)
    assert none.count == 0 and none.model == FragmentModel() and none.rate == 0.0


def test_fragments_come_back_through_the_table_channel():
    """The Table I generator with a fragment row: calibrate returns it (rate within 3 standard
    errors, p̂ and μ̂_e within 3 of theirs) and writes it in the table."""
    fragments = FragmentModel(rate=0.8, geometric_p=0.3, excess_delay_mean=6.0, toa_range=(0.0, 600.0))
    scenario = replace(PAPER, likelihood=PAPER.likelihood.with_fragments(fragments))
    runs = [run_records(scenario, labelled_steps(scenario, "table", seed, 0)) for seed in range(10)]
    result = calibrate(runs, 20, np.random.default_rng(0), scenario_types(scenario))
    f = result.fragments
    assert f.count > 200 and abs(f.rate - 0.8) <= 3 * f.rate_se
    assert abs(f.geometric_p - 0.3) <= 3 * f.geometric_p * math.sqrt((1 - f.geometric_p) / f.count)
    assert abs(f.excess_delay_mean - 6.0) <= 3 * 6.0 / math.sqrt(
        len(np.concatenate([r.fragments.excess for r in runs]))
    )
    assert result.model.fragments == f.model
    lo, hi = result.intervals["fragments"]["rate"]
    assert lo <= f.rate <= hi
    assert table_document(result, PROVENANCE)["likelihood"]["fragments"] == f.model.to_table()
    plain = [run_records(PAPER, labelled_steps(PAPER, "table", seed, 0)) for seed in range(2)]
    without = calibrate(plain, 5, np.random.default_rng(0), scenario_types(PAPER))
    assert without.fragments.count == 0 and without.model.fragments == FragmentModel()
    assert "fragments" not in table_document(without, PROVENANCE)["likelihood"]


def test_the_command_writes_a_table_that_run_uses_and_resumes(tmp_path, capsys):
    table = tmp_path / "t.toml"
    argv = [
        "calibrate",
        "paper",
        "--seeds",
        "0:3",
        "--channel",
        "table",
        "--out",
        str(table),
        "--resamples",
        "20",
    ]
    assert main(argv) == 0
    out = capsys.readouterr().out
    assert "3 runs, 3 run, 0 already finished, 0 failed" in out and "VR   geometric_p" in out
    loaded = read_likelihood(table)
    assert loaded.provenance.channel == "table" and loaded.provenance.seeds == "0:3"
    report = json.loads((tmp_path / "calibration-report.json").read_text())
    assert report["format"] == "slam5g-calibration-report/1" and report["types"]["MR"]["clusters"] > 50
    assert report["types"]["VR"]["row"] == loaded.model["VR"].to_table()
    assert main(["check", str(table)]) == 0
    assert "calibrated on 'paper' (table channel, seeds 0:3)" in capsys.readouterr().out
    # resume: a missing run is redone, a run of another identity too (and said), the rest kept
    work = tmp_path / "t-runs" / TRIALS
    run0 = CalibrationRun("paper", {}, 0, "table", 0)
    (work / run0.name / "records.json").unlink()
    records = work / CalibrationRun("paper", {}, 1, "table", 0).name / "records.json"
    doc = json.loads(records.read_text())
    records.write_text(json.dumps({**doc, "identity": "another"}))
    assert main(argv) == 0
    assert "3 runs, 2 run, 1 already finished, 1 redone" in capsys.readouterr().out
    assert read_likelihood(table).model == loaded.model  # the same records again
    # bad requests
    assert main(["calibrate", "--seeds", "4", "--out", str(table)]) == 2
    assert "expected at least 2" in capsys.readouterr().err
    assert main(["calibrate", "--seeds", "0:2", "--out", str(tmp_path / "t.json")]) == 2
    assert "expected a TOML file name" in capsys.readouterr().err


def test_run_uses_the_likelihood_table_and_validates_it(tmp_path, capsys):
    changed = tmp_path / "l.toml"
    changed.write_text(
        'format = "slam5g-likelihood/1"\n[likelihood.VR]\nfirst_path_std = [2.0, 0.2, 0.2, 0.2, 0.2]\n'
    )
    base = ["run", "--steps", "4", "--particles", "20", "--likelihood", "all-paths", "--backend", "filter"]

    def final_map(out):
        from slam5g.results import read_result

        result = read_result(out / "result-filter-all-paths.json")
        return result, [(e.type, e.position.tolist()) for e in result.steps[-1].map]

    assert main([*base, "--out", str(tmp_path / "a")]) == 0
    assert main([*base, "--likelihood-table", str(changed), "--out", str(tmp_path / "b")]) == 0
    a, map_a = final_map(tmp_path / "a")
    b, map_b = final_map(tmp_path / "b")
    assert b.config["likelihood_table"] == str(changed) and a.config["likelihood_table"] is None
    assert b.config["estimator"]["likelihood"]["VR"]["first_path_std"][0] == 2.0
    assert map_a != map_b
    capsys.readouterr()
    changed.write_text('format = "slam5g-likelihood/1"\n[likelihood.VR]\ngeometric_p = 1.5\n')
    assert main([*base, "--likelihood-table", str(changed), "--out", str(tmp_path / "c")]) == 1
    assert "likelihood, VR, geometric_p: found 1.5" in capsys.readouterr().err


def test_run_warns_when_the_table_was_calibrated_on_another_radio(tmp_path, capsys):
    table = tmp_path / "t.toml"
    table.write_text(
        'format = "slam5g-likelihood/1"\n[calibration]\nscenario = "paper"\nchannel = "phy"\n'
        'phy = "0123456789abcdef"\nseeds = "0:2"\npositions = 0\nreport = "r.json"\nversion = "0"\n'
    )
    argv = ["run", "--steps", "2", "--particles", "10", "--likelihood", "specular", "--backend", "filter"]
    assert main([*argv, "--likelihood-table", str(table), "--out", str(tmp_path / "o")]) == 0
    err = capsys.readouterr().err
    assert "warning: scenario 'paper': the likelihood table" in err
    assert "was calibrated on phy:0123456789abcdef, these measurements come from the Table I generator" in err


@pytest.mark.slow
@pytest.mark.ci
def test_the_physical_layer_table_has_the_paper_qualitative_shape_ci():
    """A CI-sized subset of the physical-layer calibration (3 seeds of 8 steps), robust
    estimate: the single-path sources have one path, the cluster sizes and first-path delay
    biases order as the paper's types, d̂ > 0 (medians 0.09 m MR, 0.12 m VR), MR's floor is 2
    or 3 and VR's first path 0.3-2 m behind (1.35 m).  The moments estimate needs the full
    sample: on these 24 steps VR's d̂ mean is -0.03 m and its bias 3.6 m."""
    scenario = PAPER.truncated(8)
    runs = [run_records(scenario, labelled_steps(scenario, "phy", seed, 0)) for seed in range(3)]
    result = calibrate(runs, 20, np.random.default_rng(0), scenario_types(scenario), "robust")
    _check_qualitative(result)
    assert result.model["MR"].min_paths in (2, 3) and 0.3 <= result.model["VR"].first_path_bias[0] <= 2.0


@pytest.fixture(scope="module")
def phy_calibration():
    """PHY.md §3.3's sample: 20 seeds of the paper's trajectory (≥ 400 clusters per type)."""
    runs = [run_records(PAPER, labelled_steps(PAPER, "phy", seed, 0)) for seed in range(20)]
    return {
        e: calibrate(runs, 50, np.random.default_rng(0), scenario_types(PAPER), e)
        for e in ("moments", "robust")
    }


@pytest.mark.slow
@pytest.mark.parametrize("estimate", ["moments", "robust"])
def test_the_physical_layer_table_has_the_paper_qualitative_shape(phy_calibration, estimate):
    """The qualitative checks of PHY.md §3.3 that the layer meets (docs/calibration.md §The
    paper scenario's table), for both estimates: one path for BS and SM, the size, bias and
    angle-std orders, d̂ > 0, MR's floor in {2, 3}, VR's first path 0.3-2 m behind the specular
    delay, the paper's "at least 4 paths are always present" for VR, and the BS stds near
    Table I."""
    result = phy_calibration[estimate]
    assert min(f.size.count for f in result.fits.values()) >= 400
    _check_qualitative(result)
    rows = result.model
    angles = {k: np.mean(rows[k].first_path_std[1:]) for k in ("BS", "SM", "MR", "VR")}
    assert angles["BS"] < angles["SM"] < angles["MR"] < angles["VR"]
    assert rows["MR"].min_paths in (2, 3) and rows["VR"].min_paths >= 4
    assert 0.3 <= rows["VR"].first_path_bias[0] <= 2.0
    # within 2x of Table I, or of the LOS path's CRB where that is larger (docs/phy.md §Against
    # Table I: no estimator meets Table I's elevation stds under the table1 preset)
    assert np.all(np.asarray(rows["BS"].first_path_std) <= 2 * np.maximum(TABLE_I["BS"].std, _los_crb()))


@pytest.mark.slow
@pytest.mark.xfail(
    strict=True,
    reason="finding (docs/calibration.md §The paper scenario's table): VR clusters hold 15 paths "
    "(median) and sizes up to 5 make under 1 % of them, so VR's floor is 6, not PHY.md's 3-5: "
    "the 200 m x 80 m ER walls spread a very rough wall's diffuse power over more resolution "
    "cells than the paper's (whose VR clusters hold at most 13 paths)",
)
def test_the_physical_layer_table_has_phy_md_s_vr_size_floor(phy_calibration):
    for estimate, result in phy_calibration.items():
        assert result.model["VR"].min_paths in (3, 4, 5), estimate


def _check_qualitative(result) -> None:
    fits, rows = result.fits, result.model
    assert fits["BS"].size.multipath <= 0.1 and fits["SM"].size.multipath <= 0.1
    size = {k: fits[k].size.mean for k in ("SM", "MR", "VR")}
    assert size["VR"] > size["MR"] > size["SM"]
    bias = {k: rows[k].first_path_bias[0] for k in ("SM", "MR", "VR")}
    assert bias["SM"] < bias["MR"] < bias["VR"]
    assert rows["MR"].diffuse_mean > 0 and rows["VR"].diffuse_mean > 0


def _los_crb() -> np.ndarray:
    """The single-path CRB std of the LOS at the paper's circle (the same at every step)."""
    from slam5g.model.simulate import seed_stream
    from slam5g.phy.config import phy_config
    from slam5g.phy.crb import single_path_crb
    from slam5g.phy.geometric import geometric_paths
    from slam5g.phy.paths import LOS

    phy = phy_config(PAPER)
    p = geometric_paths(PAPER, phy, 1, np.asarray(PAPER.vehicle.initial_state), seed_stream(0, 0))
    (i,) = np.flatnonzero(p.kind == LOS)
    return single_path_crb(phy, p.gain[i], p.aoa_az[i], p.aoa_el[i], p.aod_az[i], p.aod_el[i]).std_z


def test_the_shipped_tables_are_the_paper_scenarios_radio():
    """The calibrated tables shipped beside the paper scenario (docs/calibration.md §The paper
    scenario's table) read back valid, came from its radio and the estimator's defaults, and
    `run` takes them by name with no warning on measurements from that radio."""
    from slam5g.catalog import load_likelihood_table, shipped_tables
    from slam5g.phy.config import phy_config, phy_fingerprint
    from slam5g.phy.simulate import estimator_record

    assert {"paper", "paper-robust"} <= set(shipped_tables())
    for name, estimate in (("paper", "moments"), ("paper-robust", "robust")):
        table = load_likelihood_table(name)
        made = table.provenance
        assert (made.scenario, made.channel, made.estimate) == ("paper", "phy", estimate)
        assert made.phy == phy_fingerprint(phy_config(PAPER), estimator_record())
        assert set(table.model.rows) >= {"BS", "SM", "MR", "VR"} and table.model["VR"] != TABLE_I["VR"]
    with pytest.raises(
        FormatError, match="--likelihood-table: found 'kim2020', expected a TOML file or one of"
    ):
        load_likelihood_table("kim2020")


def test_a_table_calibrated_on_traced_paths_fits_only_traced_measurements_of_its_radio():
    from slam5g.model.likelihood import TABLE_I
    from slam5g.model.likelihood_file import LikelihoodTable, Provenance
    from slam5g.pipeline import radio_mismatch

    made = Provenance("street-canyon", "sionna", "0:2", 0, "8f5e5dc8708181bf", "r.json", "0")
    table = LikelihoodTable(TABLE_I, made, "t.toml")
    assert radio_mismatch(table, "sionna:8f5e5dc8708181bf") is None
    assert "calibrated on sionna:8f5e5dc8708181bf, these measurements come from phy:8f5e5dc8708181bf" in (
        radio_mismatch(table, "phy:8f5e5dc8708181bf")
    )


def test_a_bs_of_several_paths_gets_a_row_of_several_paths():
    """LOS clusters that hold later paths (the street canyon's ground) give the BS row of
    docs/likelihood.md §A BS cluster of several paths: min_paths 1, p̂ = 1 / mean |Z| and μ̂_e
    the mean excess delay (robust: the median / ln 2); one-path LOS clusters keep a one-path row."""
    from slam5g.model.measurements import Cluster
    from slam5g.phy.fit import fit_type

    steps = labelled_steps(PAPER, "table", 0, 0)
    one_path = run_records(PAPER, [(s, x) for s, x, _ in steps])
    assert not fit_type(one_path.types["BS"]).row().multipath
    extra = [0.5, 1.5, 4.0]
    edited, done = [], 0
    for step, state, _ in steps:
        clusters = list(step.clusters)
        los = next((j for j, c in enumerate(clusters) if c.source == "BS"), None)
        if los is not None and done < len(extra):
            z0 = clusters[los].paths[0]
            clusters[los] = Cluster(np.vstack([z0, z0 + [extra[done], 0.1, 0.0, 0.1, 0.0]]), "BS")
            done += 1
        edited.append((replace(step, clusters=tuple(clusters)), state))
    records = run_records(PAPER, edited)
    bs = records.types["BS"]
    np.testing.assert_allclose(bs.excess, extra)
    fit = fit_type(bs)
    row = fit.row()
    assert (row.min_paths, row.diffuse_mean) == (1, None)
    assert row.geometric_p == pytest.approx(len(bs.size) / (len(bs.size) + 3))
    assert row.excess_delay_mean == pytest.approx(np.mean(extra))
    assert fit.row(estimate="robust").excess_delay_mean == pytest.approx(1.5 / math.log(2.0))
    back = RunRecords.from_dict(json.loads(json.dumps(records.to_dict())))
    np.testing.assert_array_equal(back.types["BS"].excess, bs.excess)
