"""Work off the UI thread: a ``QRunnable`` that runs a function on the global pool.

Anything that may take over 100 ms (suggestion fits, decoding a clip's
thumbnails, creating a project) runs here; results, progress and errors come
back to the UI thread as queued signals.
"""

from __future__ import annotations

from PySide6.QtCore import QObject, QRunnable, QThreadPool, Signal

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
