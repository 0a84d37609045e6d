"""Ctrl-C prints one line and exits 130, at any moment of a command (issue 16, item 6)."""

import os
import signal
import subprocess
import sys
import time

import pytest

from slam5g.cli import EXIT_INTERRUPTED


def interrupt(args: list[str], delay: float, cwd) -> tuple[int, str]:
    """Start ``python -m slam5g ARGS`` in its own process group, send the group SIGINT after
    ``delay`` seconds (as a terminal's Ctrl-C does), and return the status and stderr."""
    process = subprocess.Popen(
        [sys.executable, "-m", "slam5g", *args],
        cwd=cwd,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )
    time.sleep(delay)
    os.killpg(process.pid, signal.SIGINT)
    _, err = process.communicate(timeout=60)
    return process.returncode, err


# From the interpreter's first imports (numpy, GTSAM) to the middle of the simulation.
@pytest.mark.parametrize("delay", [0.15, 0.4, 0.8, 1.3, 2.5])
def test_ctrl_c_during_simulate_is_one_line(delay, tmp_path):
    status, err = interrupt(["simulate", "paper", "--channel", "phy", "--out", "m.json"], delay, tmp_path)
    assert status == EXIT_INTERRUPTED, err
    assert err.strip() in ("slam5g: interrupted", "slam5g simulate: interrupted"), err
    assert list(tmp_path.iterdir()) == []  # nothing half-written


def test_ctrl_c_during_run_is_one_line_and_leaves_no_staging_folder(tmp_path):
    args = ["run", "paper", "--particles", "300", "--out", "out"]
    status, err = interrupt(args, 4.0, tmp_path)
    assert status == EXIT_INTERRUPTED, err
    assert err.strip() == "slam5g run: interrupted", err
    assert list(tmp_path.iterdir()) == []


# While trials run on the local cluster (its workers started with SIGINT ignored).
@pytest.mark.parametrize("delay", [8.0, 12.0])
def test_ctrl_c_during_a_sweep_is_one_line_from_the_sweep_and_none_from_its_workers(delay, tmp_path):
    args = ["sweep", "paper", "--seeds", "0:6", "--particles", "500", "--steps", "30", "--out", "sw"]
    status, err = interrupt(args, delay, tmp_path)
    assert status == EXIT_INTERRUPTED, err
    assert err.strip() == "slam5g sweep: interrupted; finished trials are kept in sw, rerun to continue", err


def test_ctrl_c_while_the_command_reads_its_arguments_is_one_line(tmp_path):
    """The window between the imports and the command's own handler (building the parser,
    reading the arguments) is covered too: a SIGINT sent from inside ``build_parser``."""
    code = (
        "import os, signal, sys\n"
        "import slam5g.cli as cli\n"
        "build = cli.build_parser\n"
        "def interrupted():\n"
        "    os.kill(os.getpid(), signal.SIGINT)\n"
        "    return build()\n"
        "cli.build_parser = interrupted\n"
        "from slam5g.entry import main\n"
        "sys.argv = ['slam5g', 'check', 'paper']\n"
        "sys.exit(main())\n"
    )
    command = [sys.executable, "-c", code]
    done = subprocess.run(command, cwd=tmp_path, capture_output=True, text=True, timeout=60)
    assert (done.returncode, done.stderr.strip()) == (EXIT_INTERRUPTED, "slam5g: interrupted"), done.stderr


def test_ctrl_c_that_lands_in_a_finaliser_still_stops_the_command(tmp_path):
    """The first Ctrl-C may arrive while the garbage collector runs a ``__del__`` or a weakref
    callback, where Python can only print "Exception ignored" and go on (seen once in CI, in
    ``slam5g run``).  The command's unraisable hook delivers it again, so the command stops with
    its one line: here the interrupt is raised inside a ``__del__``, and the command would
    otherwise finish."""
    code = (
        "import signal, sys, time\n"
        "import slam5g.cli as cli\n"
        "class Trap:\n"
        "    def __del__(self):\n"
        "        cli._interrupt_once(signal.SIGINT, None)\n"
        "def command(args):\n"
        "    Trap()\n"
        "    for _ in range(200):\n"
        "        time.sleep(0.005)\n"
        "    print('finished', file=sys.stderr)\n"
        "    return 0\n"
        "cli.cmd_check = command\n"
        "from slam5g.entry import main\n"
        "sys.argv = ['slam5g', 'check', 'paper']\n"
        "sys.exit(main())\n"
    )
    done = subprocess.run(
        [sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True, timeout=60
    )
    assert (done.returncode, done.stderr.strip()) == (EXIT_INTERRUPTED, "slam5g check: interrupted"), (
        done.stderr
    )
