"""A run's outputs appear together or not at all (issue 16, item 1; docs/files.md §Output folders)."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

import slam5g.pipeline as pipeline
import slam5g.publish as publish
from slam5g.cli import EXIT_INTERNAL, EXIT_INTERRUPTED, EXIT_USAGE, main

SMALL = ["run", "paper", "--known-vehicle", "--steps", "4"]


def contents(folder: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir())}


def siblings(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.parent.iterdir() if p.name != folder.name)


@pytest.fixture
def good_run(tmp_path):
    out = tmp_path / "out"
    assert main([*SMALL, "--seed", "0", "--out", str(out)]) == 0
    return out


def test_a_run_publishes_its_outputs_with_a_manifest(good_run):
    manifest = json.loads((good_run / publish.MANIFEST).read_text())
    names = sorted(p.name for p in good_run.iterdir() if p.name != publish.MANIFEST)
    assert manifest == {"format": publish.MANIFEST_FORMAT, "files": names}
    assert "metrics.json" in names and "result-filter-specular.json" in names
    files = [m["file"] for m in json.loads((good_run / "metrics.json").read_text())["results"]]
    assert files == [
        str(good_run / "result-filter-all-paths.json"),
        str(good_run / "result-filter-specular.json"),
    ]
    assert siblings(good_run) == []  # no staging folder is left behind


def test_an_interrupted_run_leaves_the_previous_outputs_untouched(good_run, monkeypatch, capsys):
    before = contents(good_run)
    written = []

    def write_then_interrupt(estimate, path):
        if written:
            raise KeyboardInterrupt
        written.append(path)
        return publish.write_atomic(path, "{}")

    monkeypatch.setattr(pipeline, "write_result", write_then_interrupt)
    assert main([*SMALL, "--seed", "1", "--out", str(good_run)]) == EXIT_INTERRUPTED
    assert written  # one result of seed 1 was written, into the staging folder
    assert contents(good_run) == before
    assert siblings(good_run) == []


def test_a_failing_plot_step_leaves_the_previous_outputs_untouched(good_run, monkeypatch, capsys):
    before = contents(good_run)

    def broken_draw(*args):
        raise ValueError("Number of columns must be a positive integer")

    monkeypatch.setattr(pipeline, "draw", broken_draw)
    assert main([*SMALL, "--seed", "1", "--out", str(good_run)]) == EXIT_INTERNAL
    assert contents(good_run) == before


def test_a_failing_run_keeps_the_rank_files_of_the_previous_one(tmp_path, monkeypatch, capsys):
    out = tmp_path / "out"
    args = ["run", "paper", "--particles", "20", "--steps", "3", "--likelihood", "specular"]
    assert main([*args, "--backend", "smoother", "--hypotheses", "2", "--out", str(out)]) == 0
    ranks = sorted(p.name for p in out.glob("result-smoother-specular-rank*.json"))
    assert ranks == ["result-smoother-specular-rank2.json"]
    before = contents(out)

    def broken_smoother(*args):
        raise RuntimeError("Indeterminant linear system detected")

    monkeypatch.setattr(pipeline, "run_smoother", broken_smoother)
    assert main([*args, "--backend", "smoother", "--hypotheses", "3", "--out", str(out)]) == EXIT_INTERNAL
    assert contents(out) == before


def test_a_new_run_replaces_the_old_outputs_and_keeps_other_files(good_run):
    (good_run / "notes.txt").write_text("mine")
    assert main([*SMALL, "--seed", "1", "--likelihood", "specular", "--out", str(good_run)]) == 0
    names = {p.name for p in good_run.iterdir()}
    assert "result-filter-all-paths.json" not in names  # an output of the earlier run, not of this one
    assert {"result-filter-specular.json", "metrics.json", "notes.txt"} <= names
    assert (good_run / "notes.txt").read_text() == "mine"
    metrics = json.loads((good_run / "metrics.json").read_text())["results"]
    assert [m["likelihood"] for m in metrics] == ["specular"]


def test_a_folder_written_before_manifests_is_recognised_by_name(good_run):
    (good_run / publish.MANIFEST).unlink()
    (good_run / "m.json").write_text("{}")
    assert main([*SMALL, "--likelihood", "specular", "--out", str(good_run)]) == 0
    names = {p.name for p in good_run.iterdir()}
    assert "result-filter-all-paths.json" not in names and "m.json" in names


def test_without_an_atomic_exchange_the_two_renames_publish_the_same(good_run, monkeypatch):
    monkeypatch.setattr(publish, "_exchange", lambda a, b: False)
    assert main([*SMALL, "--likelihood", "specular", "--out", str(good_run)]) == 0
    assert "result-filter-all-paths.json" not in {p.name for p in good_run.iterdir()}
    assert siblings(good_run) == []


@pytest.mark.parametrize(
    ("make", "out", "words"),
    [
        (None, "", "expected the name of an output folder"),
        (None, ".", "expected the name of an output folder"),
        ("file", "out", "a file; expected an output folder"),
        ("subfolder", "out", "holds the folder 'trials'"),
    ],
)
def test_output_folders_that_cannot_be_published_are_refused_before_any_work(
    make, out, words, tmp_path, monkeypatch, capsys
):
    monkeypatch.chdir(tmp_path)
    if make == "file":
        Path(out).write_text("x")
    if make == "subfolder":
        (Path(out) / "trials").mkdir(parents=True)

    def no_work(*args, **kwargs):
        raise AssertionError("the run started")

    monkeypatch.setattr(pipeline, "load_measurements", no_work)
    assert main([*SMALL, "--out", out]) == EXIT_USAGE
    assert words in capsys.readouterr().err


def test_staging_folders_of_dead_runs_are_removed(good_run):
    dead = subprocess.run(
        [sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True
    )
    stale = good_run.parent / f".{good_run.name}.staging-{int(dead.stdout)}-0123abcd"
    live = good_run.parent / f".{good_run.name}.staging-{os.getppid()}-0123abcd"
    stale.mkdir()
    live.mkdir()
    assert main([*SMALL, "--out", str(good_run)]) == 0
    assert not stale.exists() and live.exists()


def test_compare_refuses_to_write_over_the_results_it_compares(good_run, capsys):
    results = [str(good_run / "result-filter-all-paths.json")]
    assert main(["compare", *results, "--out", str(good_run)]) == EXIT_USAGE
    assert "holds the compared result" in capsys.readouterr().err
    assert main(["compare", *results, "--out", str(good_run.parent / "cmp")]) == 0
    assert (good_run.parent / "cmp" / "compare.md").is_file()
