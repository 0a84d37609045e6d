"""The ``slam5g`` console script and ``python -m slam5g``: Ctrl-C ends in one line, always.

The command's imports (numpy, scipy, GTSAM, matplotlib) take a second or two, before
:func:`slam5g.cli.main` can catch anything; an interrupt then would print the traceback of
whichever import it hit.  This module imports nothing heavy: it installs a handler that says
``slam5g: interrupted`` and exits 130 (nothing has been written yet), imports the command, and
hands over.
"""

from __future__ import annotations

import os
import signal
from types import FrameType

EXIT_INTERRUPTED = 130


def _interrupted_at_start(signum: int, frame: FrameType | None) -> None:
    os.write(2, b"slam5g: interrupted\n")
    os._exit(EXIT_INTERRUPTED)


def main() -> int:
    """Run the command with ``sys.argv`` (see :func:`slam5g.cli.main`)."""
    previous = signal.signal(signal.SIGINT, _interrupted_at_start)
    if previous is signal.SIG_IGN:  # started ignoring interrupts (a background job): keep it so
        signal.signal(signal.SIGINT, signal.SIG_IGN)
    from slam5g.cli import main as command

    # the handler stays while the command builds its parser and reads its arguments (nothing is
    # written yet); the command installs its own for the work and restores this one after it
    return command()
