"""The ``slam5g`` console script and ``python -m slam5g``: Ctrl-C ends in one line, always.

The command's imports (numpy, scipy, GTSAM, matplotlib) take a second or two, before
:func:`slam5g.cli.main` can catch anything; an interrupt then would print the traceback of
whichever import it hit.  This module imports nothing heavy: it installs a handler that says
``slam5g: interrupted`` and exits 130 (nothing has been written yet), imports the command, and
hands over; an interrupted command (status 130, its clean-up done) ends the process at once.
"""

from __future__ import annotations

import os
import signal
import sys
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
    status = command()
    if status == EXIT_INTERRUPTED:
        # the command has cleaned up and said so; end here with 130.  Left to finalise, the
        # interpreter sometimes ends itself by SIGINT instead (2 runs in 60 with the interrupt
        # at 0.85 s of `simulate --channel phy`), as it does for an uncaught KeyboardInterrupt
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(EXIT_INTERRUPTED)
    return status
