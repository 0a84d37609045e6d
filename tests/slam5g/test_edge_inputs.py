"""Legitimate edge inputs that used to fail, and nonsense that used to pass (issue 16, items 7 and 9)."""

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

import slam5g
from slam5g.cli import EXIT_FILE_ERROR, main
from slam5g.model.fields import FormatError, UsageError
from slam5g.report import report
from slam5g.sweep import TRIALS


@pytest.fixture(scope="module")
def no_surfaces(tmp_path_factory) -> Path:
    text = (Path(slam5g.__file__).parent / "scenarios" / "paper.toml").read_text()
    path = tmp_path_factory.mktemp("scenario") / "empty.toml"
    path.write_text(text[: text.index("[[surfaces]]")])
    return path


@pytest.mark.parametrize("mode", [["--known-vehicle"], ["--particles", "30"]])
def test_a_scenario_without_surfaces_runs(mode, no_surfaces, tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["run", str(no_surfaces), *mode, "--steps", "4", "--out", str(out)]) == 0
    metrics = json.loads((out / "metrics.json").read_text())["results"]
    assert all(m["gospa"]["overall_mean"] == 0.0 for m in metrics)  # nothing to map, nothing mapped
    assert (out / "gospa-per-type.png").is_file()


@pytest.fixture(scope="module")
def runs_of_two_lengths(tmp_path_factory) -> Path:
    """A sweep folder holding known-vehicle trials of 3 and of 5 steps (two sweeps, one folder)."""
    sweep = tmp_path_factory.mktemp("sweep")
    for steps in (3, 5):
        for seed in (0, 1):
            out = sweep / "runs" / f"k{steps}-s{seed}"
            args = ["run", "paper", "--known-vehicle", "--likelihood", "all-paths", "--steps", str(steps)]
            assert main([*args, "--seed", str(seed), "--out", str(out)]) == 0
            trial = sweep / TRIALS / f"paper-all-paths-known-vehicle-k{steps}-seed{seed}"
            trial.mkdir(parents=True)
            shutil.copy(out / "result-filter-all-paths.json", trial)
    shutil.rmtree(sweep / "runs")
    return sweep


def test_report_over_sweeps_of_different_lengths(runs_of_two_lengths):
    table = report(runs_of_two_lengths)
    assert "| paper | filter, all-paths, known vehicle, 3 steps | 2 |" in table
    assert "| paper | filter, all-paths, known vehicle, 5 steps | 2 |" in table


def test_report_refuses_a_result_whose_metrics_overflow(runs_of_two_lengths, tmp_path):
    shutil.copytree(runs_of_two_lengths, tmp_path / "sweep")
    (tmp_path / "sweep" / "report.md").unlink(missing_ok=True)
    path = next((tmp_path / "sweep" / TRIALS).glob("*k3-seed0/result-*.json"))
    doc = json.loads(path.read_text())
    for step in doc["steps"]:
        step["map"] = [dict(step["map"][0], position=[1e300, 0.0, 0.0])] if step["map"] else []
    path.write_text(json.dumps(doc))
    with pytest.raises((FormatError, UsageError)) as error:
        report(tmp_path / "sweep")
    assert str(path) in str(error.value)
    assert not (tmp_path / "sweep" / "report.md").exists()


@pytest.mark.parametrize(
    ("cov", "words"),
    [
        (
            np.diag([1.0, 1.0, -1.0, 1.0]),
            "a positive semi-definite covariance (its smallest eigenvalue is -1)",
        ),
        (np.eye(4) + np.triu(np.ones((4, 4)), 1), "a symmetric covariance matrix"),
    ],
)
def test_a_result_with_a_covariance_that_is_not_one_is_refused(cov, words, tmp_path, capsys):
    out = tmp_path / "out"
    run = "run paper --particles 20 --steps 3 --likelihood specular --backend filter --out".split()
    assert main([*run, str(out)]) == 0
    path = out / "result-filter-specular.json"
    doc = json.loads(path.read_text())
    doc["steps"][1]["vehicle_cov"] = cov.tolist()
    path.write_text(json.dumps(doc))
    capsys.readouterr()
    assert main(["evaluate", str(path), "--out", str(tmp_path / "m.json")]) == EXIT_FILE_ERROR
    err = capsys.readouterr().err
    assert "step 2, vehicle_cov" in err and words in err


def test_measurements_of_another_scenario_are_run_with_a_warning(tmp_path, capsys):
    measurements = tmp_path / "kim.json"
    assert main(["simulate", "kim2020", "--steps", "3", "--out", str(measurements)]) == 0
    out = tmp_path / "out"
    args = ["run", "paper", "--measurements", str(measurements), "--known-vehicle", "--out", str(out)]
    assert main(args) == 0
    err = capsys.readouterr().err
    assert (
        f"slam5g run: warning: {measurements}: its truth has the landmarks SM, SM, SM, SM, SP, SP, SP, SP, "
        "scenario 'paper' has SM, MR, VR, MR; the metrics use the file's truth"
    ) in err
    own = tmp_path / "paper.json"
    assert main(["simulate", "paper", "--steps", "3", "--out", str(own)]) == 0
    capsys.readouterr()
    assert main(["run", "paper", "--measurements", str(own), "--known-vehicle", "--out", str(out)]) == 0
    assert "warning" not in capsys.readouterr().err


def exit_status(args: list[str]) -> int:
    """``main``'s status, whether it returns it or argparse exits with it."""
    try:
        return main(args)
    except SystemExit as e:
        return int(e.code)


ONE_LINE_ERRORS = [
    (
        ["run", "paper", "--particles", "abc"],
        "slam5g run: error: argument --particles: found 'abc', expected a whole number "
        "(see slam5g run --help)",
    ),
    (["check"], "slam5g check: error: the following arguments are required: FILE (see slam5g check --help)"),
    (
        ["run", "paper", "--likelihood-table", ""],
        "slam5g run: error: argument: --likelihood-table: found '', expected a TOML file or one of "
        "paper, paper-robust",
    ),
    (
        ["simulate", "paper", "--out", ""],
        "slam5g simulate: error: --out: found '', expected the name of a measurement file to write",
    ),
    (
        ["run", "paper", "--measurements", "", "--out", "o"],
        "slam5g run: error: .: found a folder, expected a regular file",
    ),
]


@pytest.mark.parametrize(("args", "line"), ONE_LINE_ERRORS)
def test_argument_errors_are_one_line_and_empty_names_are_not_ignored(
    args, line, tmp_path, monkeypatch, capsys
):
    monkeypatch.chdir(tmp_path)
    assert exit_status(args) in (1, 2)
    assert capsys.readouterr().err.strip() == line


def test_a_diverged_estimate_is_named_and_not_written(tmp_path):
    from dataclasses import replace

    from slam5g.frontend.pmbm import FilterError
    from slam5g.results import read_result, write_result

    out = tmp_path / "out"
    run = "run paper --particles 20 --steps 3 --likelihood specular --backend filter --out".split()
    assert main([*run, str(out)]) == 0
    estimate = read_result(out / "result-filter-specular.json")
    bad = replace(
        estimate,
        steps=(
            estimate.steps[0],
            replace(estimate.steps[1], vehicle=np.full_like(estimate.steps[1].vehicle, np.inf)),
            *estimate.steps[2:],
        ),
    )
    target = tmp_path / "r.json"
    words = r"r.json: step 2, vehicle\[0\]: the filter estimate \(specular\) is inf: the estimator"
    with pytest.raises(FilterError, match=words):
        write_result(bad, target)
    assert not target.exists()
