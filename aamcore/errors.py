"""Error types for user-facing failures.

Every error a user can cause (a bad file, a missing model, a wrong option)
is an :class:`AamError`.  The CLI prints ``str(error)`` as one line on stderr
and exits non-zero; the GUI shows it in a dialog.  Anything else escaping
the library is a bug.
"""

from __future__ import annotations

from pathlib import Path


class AamError(Exception):
    """Base class of every error a user can cause."""


class Cancelled(AamError):
    """Raised by a progress callback to stop long work early."""

    def __init__(self, message: str = "cancelled by the user"):
        super().__init__(message)


class FileFormatError(AamError):
    """A file could not be read: names the file, and the line where known.

    Parameters
    ----------
    path : str or Path
        The file at fault.
    message : str
        What was wrong, and what was expected.
    line : int, optional
        1-based line number in the file, where there is one.
    """

    def __init__(self, path, message: str, line: int | None = None):
        self.path = Path(path) if path is not None else None
        self.line = line
        self.reason = message
        where = f"{self.path}" if self.path is not None else "<input>"
        if line is not None:
            where += f":{line}"
        super().__init__(f"{where}: {message}")


class LandmarkFileError(FileFormatError):
    """A landmark file is truncated, malformed, or holds implausible points."""


class VideoError(FileFormatError):
    """A video file is missing, corrupt or of an unsupported format."""


class ProjectError(AamError):
    """A project folder is missing, broken, or asked to do something impossible."""


class ModelError(AamError):
    """A model cannot be built, loaded or used (too few frames, bad file...)."""
