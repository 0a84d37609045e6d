"""`slam5g run --known-vehicle` and `slam5g evaluate` end to end."""

import json
from pathlib import Path

import numpy as np
import pytest

from slam5g.cli import main
from slam5g.model.measurements import read_measurements
from slam5g.results import estimate_to_dict, parse_result, read_result

ROOT = Path(__file__).resolve().parents[2]
UNSEEN = sorted((ROOT / "tests" / "data" / "scenarios").glob("*.toml"))


@pytest.fixture(scope="module")
def paper_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("run")
    assert main(["run", "paper", "--known-vehicle", "--seed", "1", "--out", str(out)]) == 0
    return out


def test_run_writes_results_metrics_and_plots(paper_run):
    names = {p.name for p in paper_run.iterdir()}
    assert {"result-filter-all-paths.json", "result-filter-specular.json", "metrics.json"} <= names
    assert {"gospa-per-type.png", "gospa-overall.png", "map.png"} <= names
    metrics = json.loads((paper_run / "metrics.json").read_text())["results"]
    assert [(m["backend"], m["likelihood"]) for m in metrics] == [
        ("filter", "all-paths"),
        ("filter", "specular"),
    ]


def test_paper_run_maps_all_four_surfaces_with_the_right_types(paper_run):
    result = read_result(paper_run / "result-filter-all-paths.json")
    last = result.steps[-1].map
    truth = result.truth.landmarks
    assert sorted(e.type for e in last) == sorted(t for t, _ in truth)
    for t, x in truth:
        assert min(np.linalg.norm(e.position - x) for e in last if e.type == t) < 2.0
    m = json.loads((paper_run / "metrics.json").read_text())["results"][0]
    assert all(v is not None for v in m["time_to_map"].values())
    assert m["type_accuracy"] == 1.0 and m["vehicle"]["nees"] is None and m["vehicle"]["position_mae"] == 0.0
    assert m["gospa"]["overall"][-1] < 2.0 and len(m["gospa"]["overall"]) == 40


def test_result_files_round_trip(paper_run):
    path = paper_run / "result-filter-specular.json"
    doc = json.loads(path.read_text())
    assert estimate_to_dict(parse_result(doc, str(path))) == doc
    assert doc["config"]["known_vehicle"] is True and doc["config"]["seed"] == 1
    assert len(doc["bound"]["landmark_std"]) == 4 and np.all(np.array(doc["bound"]["vehicle_std"]) == 0)


def test_evaluate_reproduces_the_run_metrics(paper_run, tmp_path, capsys):
    files = [str(paper_run / f"result-filter-{v}.json") for v in ("all-paths", "specular")]
    out = tmp_path / "m.json"
    assert main(["evaluate", *files, "--out", str(out)]) == 0
    again = json.loads(out.read_text())["results"]
    before = json.loads((paper_run / "metrics.json").read_text())["results"]
    for a, b in zip(again, before, strict=True):
        assert a["gospa"] == b["gospa"] and a["time_to_map"] == b["time_to_map"]
    assert "| filter | all-paths |" in capsys.readouterr().out


def test_run_reads_a_measurement_file(tmp_path):
    m = tmp_path / "m.json"
    assert main(["simulate", "kim2020", "--seed", "2", "--steps", "6", "--out", str(m)]) == 0
    out = tmp_path / "o"
    args = ["run", "kim2020", "--known-vehicle", "--measurements", str(m), "--likelihood", "specular"]
    assert main([*args, "--out", str(out)]) == 0
    result = read_result(out / "result-filter-specular.json")
    assert len(result.steps) == 6 and result.config["measurements"] == str(m)
    np.testing.assert_array_equal(result.truth.trajectory, read_measurements(m).truth.trajectory)


def test_run_checks_the_measurements_against_the_scenario(tmp_path, capsys):
    m = tmp_path / "m.json"
    main(["simulate", "kim2020", "--steps", "2", "--out", str(m)])
    doc = json.loads(m.read_text())
    doc["dt"] = 0.25
    del doc["truth"]
    for c in (c for s in doc["steps"] for c in s["clusters"]):
        c.pop("source")
    m.write_text(json.dumps(doc))
    assert (
        main(["run", "kim2020", "--known-vehicle", "--measurements", str(m), "--out", str(tmp_path / "o")])
        == 2
    )
    assert "dt: found 0.25, expected 0.5" in capsys.readouterr().err
    doc["dt"] = 0.5
    m.write_text(json.dumps(doc))
    assert (
        main(["run", "kim2020", "--known-vehicle", "--measurements", str(m), "--out", str(tmp_path / "o")])
        == 2
    )
    assert "--known-vehicle needs the true trajectory" in capsys.readouterr().err


@pytest.mark.parametrize("path", UNSEEN, ids=[p.stem for p in UNSEEN])
def test_unseen_scenarios_are_mapped(path, tmp_path):
    """Scenarios nothing was tuned on: every surface mapped with the right type."""
    out = tmp_path / "o"
    assert (
        main(
            [
                "run",
                str(path),
                "--known-vehicle",
                "--likelihood",
                "all-paths",
                "--seed",
                "3",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    m = json.loads((out / "metrics.json").read_text())["results"][0]
    assert all(v is not None for v in m["time_to_map"].values())
    assert m["type_accuracy"] == 1.0 and m["final"]["gospa_overall"] < 3.0


def test_slam_run_writes_the_vehicle_block_and_plots(tmp_path):
    out = tmp_path / "slam"
    assert (
        main(
            [
                "run",
                "paper",
                "--particles",
                "60",
                "--steps",
                "6",
                "--likelihood",
                "all-paths",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    metrics = json.loads((out / "metrics.json").read_text())["results"][0]
    v = metrics["vehicle"]
    assert len(v["position_error"]) == 6 and v["position_mae"] < 0.2 and len(v["nees"]) == 6
    assert 0 < v["position_bound_rmse"] < 0.05
    result = read_result(out / "result-filter-all-paths.json")
    assert result.config["particles"] == 60 and result.known_vehicle is False
    assert result.config["proposal"] == "informed" and np.all(result.bound.vehicle_std > 0)
    assert np.all(np.linalg.eigvalsh(result.steps[-1].vehicle_cov) >= 0)
    assert {"vehicle-errors.png", "vehicle-mae.png"} <= {p.name for p in out.iterdir()}


def test_slam_runs_reproduce_by_seed(tmp_path):
    docs = []
    for name in ("a", "b"):
        out = tmp_path / name
        main(
            [
                "run",
                "kim2020",
                "--particles",
                "20",
                "--steps",
                "3",
                "--likelihood",
                "specular",
                "--seed",
                "5",
                "--out",
                str(out),
            ]
        )
        doc = json.loads((out / "result-filter-specular.json").read_text())
        docs.append([s["vehicle"] for s in doc["steps"]])
    assert docs[0] == docs[1]


def test_workers_change_no_result(tmp_path):
    # --workers 2: the two likelihoods in two forked processes; the result files and metrics
    # are those of the runs one after another in this process (the threads: test_parallel.py)
    args = ["run", "paper", "--particles", "20", "--steps", "3", "--seed", "3"]
    docs = {}
    for workers in ("1", "2"):
        out = tmp_path / workers
        assert main([*args, "--workers", workers, "--out", str(out)]) == 0
        files = sorted(p for p in out.glob("*.json") if p.name != "slam5g-outputs.json")  # the manifest
        docs[workers] = {p.name: _untimed(json.loads(p.read_text())) for p in files}
    assert len(docs["1"]) == 5 and docs["1"] == docs["2"]


def test_islands_run_in_the_workers_and_change_no_result(tmp_path, capsys):
    # one likelihood: --workers 2 runs its two islands in two processes (the islands' maths:
    # tests/frontend/test_islands.py); the files are those of the islands in turn
    args = ["run", "paper", "--particles", "20", "--steps", "3", "--seed", "3", "--likelihood", "all-paths"]
    docs = {}
    for workers in ("1", "2"):
        out = tmp_path / workers
        assert main([*args, "--islands", "2", "--workers", workers, "--out", str(out)]) == 0
        files = sorted(p for p in out.glob("*.json") if p.name != "slam5g-outputs.json")
        docs[workers] = {p.name: _untimed(json.loads(p.read_text())) for p in files}
    assert docs["1"] == docs["2"] and docs["1"]["result-filter-all-paths.json"]["config"]["islands"] == 2
    assert main([*args, "--particles", "2", "--islands", "3", "--out", str(tmp_path / "x")]) == 2
    assert "--islands: found 3, expected at most --particles (2)" in capsys.readouterr().err


def _untimed(doc):
    """A result or metrics document without its times, memory, file name and version."""
    if isinstance(doc, dict):
        skip = {"time_s", "runtime", "file", "version"}
        return {k: _untimed(v) for k, v in doc.items() if k not in skip}
    if isinstance(doc, list):
        return [_untimed(v) for v in doc]
    return doc


def test_run_with_both_backends_and_the_true_associations(tmp_path):
    out = tmp_path / "both"
    args = ["run", "paper", "--particles", "40", "--steps", "8", "--likelihood", "all-paths", "--seed", "2"]
    assert main([*args, "--out", str(out)]) == 0
    names = {p.name for p in out.iterdir()}
    assert {"result-filter-all-paths.json", "result-smoother-all-paths.json"} <= names
    smoother = read_result(out / "result-smoother-all-paths.json")
    assert smoother.backend == "smoother" and smoother.bound is not None and len(smoother.steps) == 8
    assert np.all(np.isfinite(smoother.bound.vehicle_std))
    truth_out = tmp_path / "truth"
    assert main([*args, "--backend", "smoother", "--associations", "truth", "--out", str(truth_out)]) == 0
    result = read_result(truth_out / "result-smoother-all-paths.json")
    assert (
        result.config["associations"] == "truth" and not (truth_out / "result-filter-all-paths.json").exists()
    )


def test_smoother_needs_an_unknown_vehicle(tmp_path, capsys):
    assert main(["run", "--known-vehicle", "--backend", "smoother", "--out", str(tmp_path)]) == 2
    assert "nothing to smooth" in capsys.readouterr().err


def test_edge_parameters_run_or_are_rejected_clearly(tmp_path, capsys):
    """p_D = 1 (nothing can be missed), a zero process-noise component (the smoother floors it),
    and p_D = 0 (a sensor that sees nothing) rejected by the reader."""
    paper = (ROOT / "slam5g" / "scenarios" / "paper.toml").read_text()
    certain = tmp_path / "pd1.toml"
    certain.write_text(
        paper.replace("detection_probability = 0.9", "detection_probability = 1.0").replace(
            "process_noise_std = [0.2, 0.2, 0.001, 0.2]", "process_noise_std = [0.2, 0.2, 0.001, 0.0]"
        )
    )
    assert main(["run", str(certain), "--known-vehicle", "--steps", "4", "--out", str(tmp_path / "a")]) == 0
    assert (
        main(
            [
                "run",
                str(certain),
                "--particles",
                "20",
                "--steps",
                "4",
                "--likelihood",
                "specular",
                "--out",
                str(tmp_path / "b"),
            ]
        )
        == 0
    )
    assert read_result(tmp_path / "b" / "result-smoother-specular.json").final.trajectory.shape == (4, 7)
    blind = tmp_path / "pd0.toml"
    blind.write_text(paper.replace("detection_probability = 0.9", "detection_probability = 0.0"))
    assert main(["run", str(blind), "--known-vehicle", "--out", str(tmp_path / "c")]) == 1
    assert (
        "detection_probability: found 0.0, expected a finite number in [0.001, 1]" in capsys.readouterr().err
    )


def test_run_smooths_the_top_hypotheses_each_reported(tmp_path, capsys):
    # ambiguous data (p_D 0.6, 20 clutter clusters per step): several distinct hypotheses survive
    text = (ROOT / "slam5g" / "scenarios" / "paper.toml").read_text()
    text = text.replace("detection_probability = 0.9", "detection_probability = 0.6")
    ambiguous = tmp_path / "ambiguous.toml"
    ambiguous.write_text(text.replace("clutter_rate = 1.0", "clutter_rate = 20.0"))
    out = tmp_path / "top"
    args = [
        "run",
        str(ambiguous),
        "--particles",
        "40",
        "--steps",
        "8",
        "--likelihood",
        "specular",
        "--seed",
        "2",
    ]
    assert main([*args, "--backend", "smoother", "--hypotheses", "5", "--out", str(out)]) == 0
    captured = capsys.readouterr()
    printed = captured.out
    n = len(list(out.glob("result-smoother-specular*.json")))
    assert 2 <= n <= 5  # at most the five asked for: fewer when fewer distinct ones exist
    if n < 5:
        assert f"warning: --hypotheses 5: the filter (specular) has {n} distinct hypotheses" in captured.err
    names = ["result-smoother-specular.json"] + [
        f"result-smoother-specular-rank{r}.json" for r in range(2, n + 1)
    ]
    results = [read_result(out / name) for name in names]
    assert [r.rank for r in results] == list(range(1, n + 1))
    weights = [r.config["log_weight"] for r in results]
    assert weights == sorted(weights, reverse=True)
    assert all(r.config["copies"] >= 1 and r.config["log_mass"] >= r.config["log_weight"] for r in results)
    assert [r.config["online"] for r in results[:2]] == [
        "each step's best pair",
        "this pair's associations up to each step",
    ]
    # distinct hypotheses give distinct maps or trajectories
    finals = [
        np.concatenate([r.final.trajectory.ravel(), *(e.position for e in r.final.map)]) for r in results
    ]
    assert all(
        a.shape != b.shape or not np.allclose(a, b) for i, a in enumerate(finals) for b in finals[i + 1 :]
    )
    metrics = json.loads((out / "metrics.json").read_text())["results"]
    assert [m["rank"] for m in metrics] == list(range(1, n + 1))
    assert all(f"smoother #{r}" in printed for r in range(2, n + 1))
    # the default run smooths the same best pair
    best = tmp_path / "best"
    assert main([*args, "--backend", "smoother", "--out", str(best)]) == 0
    default = read_result(best / "result-smoother-specular.json")
    np.testing.assert_array_equal(default.final.trajectory, results[0].final.trajectory)
    # a rerun with fewer hypotheses into the same folder leaves no stale ranks behind
    assert main([*args, "--backend", "smoother", "--out", str(out)]) == 0
    assert [f.name for f in out.glob("result-smoother-specular*.json")] == ["result-smoother-specular.json"]


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--hypotheses", "0"], "expected a positive integer or 'particles'"),
        (["--hypotheses", "two"], "found 'two'"),
        (["--hypotheses", "2", "--backend", "filter"], "add --backend smoother or both"),
        (["--hypotheses", "2", "--backend", "smoother", "--associations", "truth"], "--associations filter"),
        (["--hypotheses", "2", "--known-vehicle"], "needs an unknown vehicle"),
        (["--hypotheses", "\u00b2"], "expected a positive integer or 'particles'"),
    ],
)
def test_bad_hypothesis_selections_are_rejected(extra, message, tmp_path, capsys):
    assert main(["run", "--steps", "2", "--particles", "10", *extra, "--out", str(tmp_path)]) == 2
    assert message in capsys.readouterr().err


def test_run_with_the_hybrid_smoother_and_compare(tmp_path, capsys):
    """``--backend both`` runs the three backends; the hybrid result carries its type posteriors
    and options, reads back, and ``compare`` shows it beside the filter and the smoother."""
    out = tmp_path / "all"
    args = ["run", "paper", "--particles", "30", "--steps", "6", "--likelihood", "specular", "--seed", "2"]
    assert main([*args, "--backend", "both", "--max-leaves", "50", "--out", str(out)]) == 0
    names = {p.name for p in out.iterdir()}
    assert {f"result-{b}-specular.json" for b in ("filter", "smoother", "smoother-hybrid")} <= names
    hybrid = read_result(out / "result-smoother-hybrid-specular.json")
    assert hybrid.backend == "smoother-hybrid" and hybrid.bound is not None and len(hybrid.steps) == 6
    assert hybrid.config["hybrid"]["max_leaves"] == 50 and hybrid.config["hybrid_online"] is True
    for entry in hybrid.final.map:
        assert set(entry.type_posterior) == {"SM", "MR", "VR"}
        assert sum(entry.type_posterior.values()) == pytest.approx(1.0, abs=1e-9)
        assert max(entry.type_posterior, key=entry.type_posterior.get) == entry.type
    capsys.readouterr()
    files = [str(out / f"result-{b}-specular.json") for b in ("filter", "smoother", "smoother-hybrid")]
    assert main(["compare", *files, "--out", str(tmp_path / "cmp")]) == 0
    table = capsys.readouterr().out
    assert all(f"| {b} | specular |" in table for b in ("filter", "smoother", "smoother-hybrid"))
    default = tmp_path / "default"
    assert main([*args, "--out", str(default)]) == 0  # the default: filter and fixed-type smoother
    assert not (default / "result-smoother-hybrid-specular.json").exists()


def test_run_with_a_robust_smoother(tmp_path, capsys):
    """``--robust`` gives the fixed-type smoother a kernel (recorded in its result) and is refused
    where no fixed-type smoother runs."""
    args = ["run", "--particles", "30", "--steps", "6", "--likelihood", "all-paths", "--seed", "1"]
    plain, robust = tmp_path / "plain", tmp_path / "robust"
    assert main([*args, "--backend", "smoother", "--out", str(plain)]) == 0
    assert main([*args, "--backend", "smoother", "--robust", "cauchy", "--out", str(robust)]) == 0
    a = read_result(plain / "result-smoother-all-paths.json")
    b = read_result(robust / "result-smoother-all-paths.json")
    assert a.config["robust"] is None and b.config["robust"] == ["cauchy", 2.3849]
    assert not np.array_equal(a.final.trajectory, b.final.trajectory)
    capsys.readouterr()
    for extra in (["--backend", "filter"], ["--backend", "hybrid"], ["--known-vehicle"]):
        assert main([*args, *extra, "--robust", "huber", "--out", str(tmp_path / "x")]) == 2
        assert "--robust applies to the fixed-type smoother" in capsys.readouterr().err
    with pytest.raises(SystemExit) as e:
        main([*args, "--robust", "huber:0", "--out", str(tmp_path / "x")])
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert "argument --robust: found 'huber:0', expected a positive finite parameter" in err
