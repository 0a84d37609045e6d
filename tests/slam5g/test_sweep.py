"""Resumable Monte-Carlo sweeps on Dask."""

import json
import signal
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

from slam5g.catalog import load_scenario
from slam5g.cli import main
from slam5g.report import report
from slam5g.results import read_result
from slam5g.sweep import ERROR_FILE, TRIALS, make_trials, parse_seeds, run_sweep, run_trial

SCENARIO = load_scenario("paper")


def trials(seeds=range(3), backends=("filter", "smoother"), likelihoods=("all-paths",)):
    return make_trials("paper", SCENARIO, seeds, likelihoods, [15], backends, False, 3)


def result_files(out: Path) -> list[Path]:
    return sorted((out / TRIALS).glob("*/*"))


def test_a_small_sweep_on_a_two_worker_cluster(tmp_path):
    summary = run_sweep(trials(), tmp_path, workers=2)
    assert summary == {
        "trials": 3,
        "skipped": 0,
        "done": 3,
        "failed": [],
        "redone": {},
        "locked": [],
        "stale_errors": 0,
        "reruns": 0,
    }
    names = [p.relative_to(tmp_path / TRIALS).as_posix() for p in result_files(tmp_path)]
    assert names == [
        f"paper-all-paths-n15-k3-seed{s}/result-{b}-all-paths.json"
        for s in range(3)
        for b in ("filter", "smoother")
    ]
    r = read_result(tmp_path / TRIALS / "paper-all-paths-n15-k3-seed1" / "result-smoother-all-paths.json")
    assert r.config["seed"] == 1 and len(r.steps) == 3
    assert "| paper | filter, all-paths, 15 particles, 3 steps | 3 |" in report(tmp_path)
    assert (tmp_path / "report.md").exists() and (tmp_path / "report-positioning.png").exists()
    again = run_sweep(trials(), tmp_path, workers=2)
    assert again["skipped"] == 3 and again["done"] == 0


def test_a_corrupt_result_is_detected_and_redone(tmp_path):
    run_sweep(trials(backends=("filter",)), tmp_path, workers=2)
    bad = tmp_path / TRIALS / "paper-all-paths-n15-k3-seed2" / "result-filter-all-paths.json"
    good = read_result(bad)
    bad.write_text('{"format": "slam5g-result/1", "steps": [')
    summary = run_sweep(trials(backends=("filter",)), tmp_path, workers=2)
    assert summary["done"] == 1 and summary["skipped"] == 2
    redone = read_result(bad)
    assert [s.vehicle.tolist() for s in redone.steps] == [s.vehicle.tolist() for s in good.steps]


def test_a_failing_trial_is_reported_and_the_others_go_on(tmp_path):
    ok = trials(seeds=range(2), backends=("filter",))
    broken = replace(ok[0], seed=7, scenario={**ok[0].scenario, "dt": -1.0})
    summary = run_sweep([*ok, broken], tmp_path, workers=2)
    assert summary["done"] == 2 and len(summary["failed"]) == 1
    assert "dt: found -1.0, expected a finite number in (0, 3600]" in summary["failed"][0]["error"]
    assert "dt: found -1.0" in (tmp_path / TRIALS / broken.name / ERROR_FILE).read_text()
    report(tmp_path)
    assert f"- {broken.name} (see trials/{broken.name}/{ERROR_FILE})" in (tmp_path / "report.md").read_text()


def test_an_interrupted_sweep_resumes_with_every_trial_exactly_once(tmp_path):
    out = tmp_path / "sweep"
    args = [
        sys.executable,
        "-m",
        "slam5g",
        "sweep",
        "paper",
        "--seeds",
        "0:8",
        "--likelihood",
        "all-paths",
        "--backend",
        "filter",
        "--particles",
        "15",
        "--steps",
        "3",
        "--workers",
        "2",
        "--out",
        str(out),
    ]
    proc = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 120
    while time.time() < deadline and not list((out / TRIALS).glob("*/result-*.json")):
        time.sleep(0.2)
    proc.send_signal(signal.SIGINT)  # Ctrl-C
    _, err = proc.communicate(timeout=120)
    first = {p.parent.name for p in (out / TRIALS).glob("*/result-*.json")}
    assert first, err
    # an interrupted write leaves at most a hidden temporary file, which the next run removes
    stale = next(iter((out / TRIALS).iterdir())) / ".result-filter-all-paths.json.tmp999"
    stale.write_text("partial")
    rerun = subprocess.run(args, capture_output=True, text=True, check=False, timeout=300)
    assert rerun.returncode == 0, rerun.stderr
    files = sorted((out / TRIALS).glob("*/*"))
    assert [f.name for f in files] == ["result-filter-all-paths.json"] * 8
    assert not [f for f in (out / TRIALS).rglob(".*")]
    assert f"8 trials, {8 - len(first)} run, {len(first)} already finished, 0 failed" in rerun.stdout


def test_sweep_arguments(tmp_path, capsys):
    assert list(parse_seeds("3:6")) == [3, 4, 5] and list(parse_seeds("4")) == [4]
    assert main(["sweep", "--seeds", "5:5", "--out", str(tmp_path)]) == 2  # a usage error
    assert "expected A:B with A < B" in capsys.readouterr().err
    assert main(["sweep", "--seeds", "0:1", "--backend", "kalman", "--out", str(tmp_path)]) == 2
    assert "--backend: found 'kalman'" in capsys.readouterr().err
    # issue 16, item 7: an empty selection ran nothing and claimed success
    for flag in ("--backend", "--likelihood"):
        assert main(["sweep", "--seeds", "0:1", flag, "", "--out", str(tmp_path)]) == 2
        assert f"{flag}: found '', expected a comma-separated list" in capsys.readouterr().err
    assert not (tmp_path / "trials").exists()
    names = {
        t.name
        for t in make_trials(
            "paper", SCENARIO, range(2), ("all-paths", "specular"), [10, 20], ("filter",), False, None
        )
    }
    assert len(names) == 8 and "paper-specular-n20-seed1" in names
    known = make_trials(
        "paper", SCENARIO, range(2), ("all-paths",), [10, 20], ("filter", "smoother"), True, None
    )
    assert len(known) == 2 and known[0].name == "paper-all-paths-known-vehicle-seed0"
    assert json.loads(json.dumps(known[0].scenario))["name"] == "paper"


def test_a_sweep_on_a_running_scheduler(tmp_path):
    from dask.distributed import LocalCluster

    with LocalCluster(n_workers=1, threads_per_worker=1, dashboard_address=None) as cluster:
        summary = run_sweep(
            trials(seeds=range(2), backends=("filter",)), tmp_path, scheduler=cluster.scheduler_address
        )
        assert summary["done"] == 2 and cluster.scheduler_address.startswith("tcp://127.0.0.1")
    assert len(result_files(tmp_path)) == 2


def test_a_trial_through_the_physical_layer(tmp_path):
    """``sweep --channel phy``: the trial simulates through the physical layer, and its folder
    name keeps it apart from the table channel's trial of the same seed."""
    (trial,) = make_trials("paper", SCENARIO, [0], ("all-paths",), [10], ("filter",), False, 2, "phy")
    (table,) = make_trials("paper", SCENARIO, [0], ("all-paths",), [10], ("filter",), False, 2)
    assert trial.name == "paper-phy-all-paths-n10-k2-seed0" != table.name
    assert run_trial(trial, str(tmp_path)) == {"trial": trial.name, "ok": True}
    (path,) = trial.result_files(tmp_path)
    assert read_result(path).config["channel"] == "phy"


def test_a_trial_with_a_likelihood_table(tmp_path):
    """``sweep --likelihood-table``: the table travels with the trial as data, names its folder
    by its content, and is what the trial's estimators used."""
    table = tmp_path / "l.toml"
    table.write_text('format = "slam5g-likelihood/1"\n[likelihood.VR]\ngeometric_p = 0.5\n')
    (trial,) = make_trials(
        "paper", SCENARIO, [0], ("all-paths",), [10], ("filter",), False, 2, "table", str(table)
    )
    assert trial.name.startswith("paper-lt") and trial.name.endswith("-all-paths-n10-k2-seed0")
    table.write_text('format = "slam5g-likelihood/1"\n[likelihood.VR]\ngeometric_p = 0.4\n')
    (other,) = make_trials(
        "paper", SCENARIO, [0], ("all-paths",), [10], ("filter",), False, 2, "table", str(table)
    )
    assert other.name != trial.name
    assert run_trial(other, str(tmp_path)) == {"trial": other.name, "ok": True}
    (path,) = other.result_files(tmp_path)
    config = read_result(path).config
    assert (
        config["likelihood_table"] == str(table)
        and config["estimator"]["likelihood"]["VR"]["geometric_p"] == 0.4
    )
    table.write_text('format = "slam5g-likelihood/1"\n[likelihood.VR]\ngeometric_p = 0\n')
    assert (
        main(["sweep", "--seeds", "0:1", "--likelihood-table", str(table), "--out", str(tmp_path / "s")]) == 1
    )


def test_a_sweep_with_the_hybrid_smoother(tmp_path):
    """``--backend hybrid`` writes result-smoother-hybrid-<likelihood>.json per trial, which
    counts as finished on a rerun and appears in the report."""
    todo = trials(seeds=range(1), backends=("filter", "hybrid"), likelihoods=("specular",))
    assert run_sweep(todo, tmp_path, workers=1, processes=False)["done"] == 1
    names = [p.name for p in result_files(tmp_path)]
    assert names == ["result-filter-specular.json", "result-smoother-hybrid-specular.json"]
    assert run_sweep(todo, tmp_path, workers=1, processes=False)["skipped"] == 1
    assert "smoother-hybrid, specular, 15 particles" in report(tmp_path)


def test_a_sweep_with_a_robust_smoother(tmp_path, capsys):
    """``sweep --robust``: the kernel names the trial's folder, is part of its identity (a trial
    without one keeps the identity of earlier versions) and is what its smoother used."""
    (plain,) = trials(seeds=range(1))
    (robust,) = make_trials(
        "paper", SCENARIO, [0], ("all-paths",), [15], ("filter", "smoother"), False, 3, robust=("cauchy", 1.0)
    )
    assert robust.name == plain.name.replace("-seed0", "-cauchy1-seed0") and robust.identity != plain.identity
    assert run_trial(robust, str(tmp_path)) == {"trial": robust.name, "ok": True}
    smoother = read_result(robust.result_files(tmp_path)[1])
    assert smoother.backend == "smoother" and smoother.config["robust"] == ["cauchy", 1.0]
    argv = ["sweep", "--seeds", "0:1", "--steps", "2", "--particles", "10", "--robust", "huber"]
    assert main([*argv, "--backend", "filter", "--out", str(tmp_path / "s")]) == 2
    assert "--robust applies to the fixed-type smoother" in capsys.readouterr().err
