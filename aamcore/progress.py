"""Progress reporting for long work, shared by the CLI and the GUI.

Long library functions take ``progress``: a callable ``progress(done, total)``
(or None).  The CLI passes a :class:`aamcore.cli.progress.ProgressBar` that draws
on stderr; the GUI passes a function that emits a Qt signal.  A callback may raise
:class:`aamcore.errors.Cancelled` to stop the work.
"""

from __future__ import annotations


def report(progress, done: int, total: int) -> None:
    """Call ``progress(done, total)`` if a callback was given."""
    if progress is not None:
        progress(done, total)
