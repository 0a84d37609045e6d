"""The README's snippets run as written: every ``python`` block is executed, in a folder that
holds the files it names (a measurement file and an estimator configuration from elsewhere)."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from slam5g.catalog import load_scenario
from slam5g.model.estimator import write_estimator
from slam5g.model.measurements import write_measurements
from slam5g.model.simulate import seed_stream, simulate

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text()


def blocks(language: str) -> list[str]:
    return re.findall(rf"```{language}\n(.*?)```", README, re.S)


def quick_start() -> list[str]:
    section = README.split("## Quick start", 1)[1]
    block = re.search(r"```sh\n(.*?)```", section, re.S)
    assert block is not None
    return [line for line in block.group(1).splitlines() if line.strip()]


def test_the_quick_start_is_two_commands_that_ci_runs():
    """.ci/run reads the same block; here only that it is two commands of the documented form."""
    main_job, tests = quick_start()
    assert main_job.endswith("slam5g run") and tests.endswith("pytest")


def own_data(folder: Path) -> None:
    """The files of the "Own data" section: measurements with truth (a short simulated file, so
    that the snippets run as they are) and an estimator configuration."""
    scenario = load_scenario("paper").truncated(6)
    write_measurements(simulate(scenario, seed_stream(3, 0)), folder / "my-measurements.json")
    write_estimator(scenario.estimator, folder / "my-estimator.toml")


@pytest.mark.parametrize("index", range(len(blocks("python"))))
def test_a_python_snippet_runs(index, tmp_path):
    own_data(tmp_path)
    (tmp_path / "snippet.py").write_text(blocks("python")[index])
    done = subprocess.run(
        [sys.executable, "snippet.py"],
        cwd=tmp_path,
        env={**os.environ, "MPLBACKEND": "Agg"},
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip(), "every snippet prints what it computed"


def test_the_own_data_command_runs(tmp_path):
    """The command-line form of the own-data snippet, and ``check`` on both files."""
    own_data(tmp_path)
    cli = [sys.executable, "-m", "slam5g"]
    files = ["my-measurements.json", "my-estimator.toml"]
    checked = subprocess.run([*cli, "check", *files], cwd=tmp_path, capture_output=True, text=True)
    assert checked.returncode == 0, checked.stderr
    assert "valid slam5g-estimator/1" in checked.stdout
    command = (
        "slam5g run --measurements my-measurements.json --estimator my-estimator.toml "
        "--particles 40 --likelihood all-paths"
    )
    done = subprocess.run(
        [*cli, *command.split()[1:]], cwd=tmp_path, capture_output=True, text=True, timeout=300
    )
    assert done.returncode == 0, done.stderr
    assert (tmp_path / "slam5g-out" / "result-smoother-all-paths.json").is_file()
