"""``maggie hardware-sim --slcan`` in a process of its own, for the tests that put the boards
across a process boundary from the robot (over python-can's slcan interface on a pty)."""

from __future__ import annotations

import contextlib
import signal
import subprocess
import sys
from collections.abc import Iterator


@contextlib.contextmanager
def slcan_boards(scale: float, *extra: str) -> Iterator[tuple[subprocess.Popen, str]]:
    """(the boards' process, its pty's path), at time scale ``scale``, seed 0, ``extra`` the
    command's other options (``--scenario FILE``); SIGTERM and a wait on the way out."""
    proc = subprocess.Popen([sys.executable, "-m", "maggie_hw.cli", "hardware-sim", "--slcan",
                             "--time-scale", str(scale), "--seed", "0", *extra],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        path = proc.stdout.readline().strip()
        assert path.startswith("/dev/"), proc.stderr.read()
        yield proc, path
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
        proc.wait(timeout=30)
