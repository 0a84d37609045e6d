"""The README's quick start is what CI runs: exactly two commands, the second the test command."""

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def quick_start() -> list[str]:
    text = (ROOT / "README.md").read_text()
    block = re.search(r"## Quick start.*?```sh\n(.*?)```", text, re.S)
    assert block, "README has a Quick start section with a sh block"
    return [line for line in block.group(1).splitlines() if line.strip()]


def test_quick_start_has_two_commands():
    main_job, tests = quick_start()
    assert "pip install ." in main_job and main_job.endswith("slam5g run")
    assert "pip install '.[test]'" in tests and tests.endswith("pytest")


def test_ci_runs_the_readme_commands():
    ci = (ROOT / ".ci" / "run").read_text()
    assert "README.md" in ci and 'bash -c "${commands[1]}"' in ci
