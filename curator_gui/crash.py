"""The exception hook: an uncaught exception becomes a dialog and a traceback in a log file.

A slot that raises inside Qt's event loop does not stop the program: PySide6 passes
the exception to ``sys.excepthook`` and carries on.  Python's default hook prints it
on stderr, which a desktop user never sees; this one writes the whole traceback to a
log file (for the bug report) and shows a dialog saying where it is.  Work already
saved stays saved (every edit is written at once), so the dialog says so.
"""

from __future__ import annotations

import datetime
import os
import sys
import threading
import traceback
from pathlib import Path

#: The environment variable naming the log file (tests and packagers set it).
LOG_ENV = "CURATOR_GUI_LOG"


def log_path() -> Path:
    """Where tracebacks go: ``$CURATOR_GUI_LOG``, else ``~/.cache/curator-gui/crash.log``."""
    env = os.environ.get(LOG_ENV)
    if env:
        return Path(env).expanduser()
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "curator-gui" / "crash.log"


def write_log(exc_type, exc, tb, path: Path | None = None) -> Path:
    """Append one traceback, with the time, to the log file; returns the file."""
    path = log_path() if path is None else Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    stamp = datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds")
    text = "".join(traceback.format_exception(exc_type, exc, tb))
    # Appending (not the atomic writer): a log keeps every crash, and a torn last line harms nothing.
    with open(path, "a", encoding="utf-8") as f:
        f.write(f"--- {stamp} curator-gui uncaught exception\n{text}\n")
    return path


def crash_text(exc, path: Path) -> str:
    """The dialog's message: what failed, that saved work is safe, where the details are."""
    return (f"Something went wrong inside the curator ({type(exc).__name__}: {exc}).\n\n"
            f"Your saved work is safe. The details were written to {path}; "
            "please attach that file to a bug report.")


class ExceptionHook:
    """``sys.excepthook`` (and ``threading.excepthook``) that logs and shows a dialog.

    Parameters
    ----------
    parent : callable, optional
        Returns the widget to parent the dialog on (the main window), or None.
    """

    def __init__(self, parent=None):
        self.parent = parent or (lambda: None)
        self.previous = None
        self.previous_thread = None
        self.shown: list = []  # (exception, log file) of every crash seen

    def __call__(self, exc_type, exc, tb) -> None:
        if issubclass(exc_type, KeyboardInterrupt):  # Ctrl+C in a terminal: quit as usual
            (self.previous or sys.__excepthook__)(exc_type, exc, tb)
            return
        try:
            path = write_log(exc_type, exc, tb)
        except OSError:
            path = Path("(the log file could not be written)")
            traceback.print_exception(exc_type, exc, tb)
        self.shown.append((exc, path))
        self._show(exc, path)

    def _thread_hook(self, args) -> None:
        # A plain Python thread has no event loop: log it; the dialog waits for the UI thread.
        self(args.exc_type, args.exc_value, args.exc_traceback)

    def _show(self, exc, path: Path) -> None:
        from PySide6.QtCore import QThread, QTimer
        from PySide6.QtWidgets import QApplication

        from curator_gui.errors import show_message

        app = QApplication.instance()
        if app is None:
            return

        def show():
            show_message(self.parent(), crash_text(exc, path), title="curator-gui: unexpected error")

        if QThread.currentThread() is app.thread():
            show()
        else:
            QTimer.singleShot(0, app, show)

    def install(self) -> ExceptionHook:
        self.previous, sys.excepthook = sys.excepthook, self
        self.previous_thread, threading.excepthook = threading.excepthook, self._thread_hook
        return self

    def uninstall(self) -> None:
        if sys.excepthook is self:
            sys.excepthook = self.previous or sys.__excepthook__
        if self.previous_thread is not None:
            threading.excepthook = self.previous_thread


def install_excepthook(parent=None) -> ExceptionHook:
    """Install the curator's exception hook (``curator-gui`` does this at start)."""
    return ExceptionHook(parent).install()
