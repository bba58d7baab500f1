"""The text progress bar of the command line (the library reports through ``progress(done, total)``)."""

from __future__ import annotations

import sys
import time


class ProgressBar:
    """A text progress bar on stderr: ``label [#####.....] 12/75 30.1/s``.

    Parameters
    ----------
    label : str
        What is being done.
    stream : file, optional
        Where to draw (stderr by default).
    """

    def __init__(self, label: str, stream=None, width: int = 24):
        self.label = label
        self.stream = stream if stream is not None else sys.stderr
        self.width = width
        self.t0 = time.perf_counter()
        self._last = -1.0
        self._tty = hasattr(self.stream, "isatty") and self.stream.isatty()

    def __call__(self, done: int, total: int) -> None:
        now = time.perf_counter()
        final = done >= total
        # Redraw at most 10 times a second on a terminal; on a pipe (CI logs)
        # print a handful of lines rather than thousands of carriage returns.
        if not final and now - self._last < (0.1 if self._tty else 2.0):
            return
        self._last = now
        frac = done / total if total else 1.0
        fill = int(round(frac * self.width))
        rate = done / max(now - self.t0, 1e-9)
        line = f"{self.label} [{'#' * fill}{'.' * (self.width - fill)}] {done}/{total} {rate:.1f}/s"
        if self._tty:
            self.stream.write("\r" + line + ("\n" if final else ""))
        else:
            self.stream.write(line + "\n")
        self.stream.flush()
