"""Work off the UI thread: a ``QRunnable`` that runs a function on the global pool.

Anything that may take over 100 ms (suggestion fits, decoding a clip's
thumbnails, creating a project) runs here; results, progress and errors come
back to the UI thread as queued signals.
"""

from __future__ import annotations

import os
from pathlib import Path

from PySide6.QtCore import QObject, QProcess, QProcessEnvironment, QRunnable, QThreadPool, Signal

from aamcore.errors import Cancelled


class WorkerSignals(QObject):
    """Signals of a :class:`Worker` (a QRunnable is not a QObject)."""

    result = Signal(object)
    error = Signal(object)  # the exception
    progress = Signal(int, int)  # done, total
    finished = Signal()


class Worker(QRunnable):
    """Run ``fn(*args, progress=..., **kwargs)`` on a pool thread.

    Parameters
    ----------
    fn : callable
        The work; if ``with_progress``, it receives ``progress(done, total)``.
    with_progress : bool
        Pass a ``progress`` keyword to ``fn``.

    Notes
    -----
    ``cancel()`` makes the next progress call raise :class:`aamcore.errors.Cancelled`.
    """

    def __init__(self, fn, *args, with_progress: bool = False, **kwargs):
        super().__init__()
        self.fn, self.args, self.kwargs = fn, args, kwargs
        self.with_progress = with_progress
        self.signals = WorkerSignals()
        self.cancelled = False
        self.setAutoDelete(True)

    def cancel(self) -> None:
        self.cancelled = True

    def _progress(self, done, total) -> None:
        if self.cancelled:
            raise Cancelled()
        self.signals.progress.emit(int(done), int(total))

    def run(self) -> None:
        try:
            kw = dict(self.kwargs)
            if self.with_progress:
                kw["progress"] = self._progress
            out = self.fn(*self.args, **kw)
        except BaseException as e:  # every failure reaches the UI as a dialog, never a crash
            self.signals.error.emit(e)
        else:
            self.signals.result.emit(out)
        finally:
            self.signals.finished.emit()


def start(worker: Worker, pool: QThreadPool | None = None) -> Worker:
    """Start ``worker`` on ``pool`` (the global pool by default) and return it."""
    (pool or QThreadPool.globalInstance()).start(worker)
    return worker


def read_events(process, pending: str, parse) -> tuple[list, str]:
    """The events a ``QProcess`` child has written to stdout so far, and the unfinished rest.

    The child processes (background rebuild, batch) report one event per line; ``parse``
    turns a line into ``(kind, value)`` or None (not an event).  A read may end mid-line,
    so the rest waits for the next read.
    """
    pending += bytes(process.readAllStandardOutput().data()).decode("utf-8", "replace")
    *lines, rest = pending.split("\n")
    return [e for e in map(parse, lines) if e is not None], rest


def python_child(parent, on_read, on_finished) -> QProcess:
    """A ``QProcess`` for a ``python -m`` child of this checkout (not started).

    Long background work (the model rebuild, a batch) runs in a child process so that it
    never holds the editor's interpreter lock.  ``on_read(process)`` is called when it
    writes to stdout, ``on_finished(process, exit_code)`` when it ends.
    """
    proc = QProcess(parent)
    proc.setProcessChannelMode(QProcess.ProcessChannelMode.SeparateChannels)
    env = QProcessEnvironment.systemEnvironment()
    root = str(Path(__file__).resolve().parents[1])  # where curator_gui and aamcore are
    env.insert("PYTHONPATH", os.pathsep.join(p for p in (root, env.value("PYTHONPATH")) if p))
    proc.setProcessEnvironment(env)
    proc.readyReadStandardOutput.connect(lambda p=proc: on_read(p))
    proc.finished.connect(lambda code, status, p=proc: on_finished(p, code))
    return proc
