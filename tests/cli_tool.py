"""Running the ``aamcore`` command line as a user would: a new process, its exit code and output."""

from __future__ import annotations

import subprocess
import sys


def aamcore(*args, check=True) -> subprocess.CompletedProcess:
    """``python -m aamcore ARGS`` in a new process; AssertionError with its stderr if it fails."""
    r = subprocess.run([sys.executable, "-m", "aamcore", *map(str, args)], capture_output=True, text=True)
    if check and r.returncode != 0:
        raise AssertionError(f"aamcore {' '.join(map(str, args))} failed: {r.stderr}")
    return r
