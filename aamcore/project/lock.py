"""One writer at a time per project: an advisory lock file (the ``filelock`` package).

Every command and GUI action that writes into a project holds the lock of that
project while it writes::

    with project.writing("import-landmarks"):
        ...

A second writer waits up to :data:`DEFAULT_TIMEOUT` seconds for it, then fails with
:class:`ProjectBusyError`: ``project in use by PID N (command)``.  The lock is
advisory (readers never take it) and the operating system drops it when its holder
dies, so a killed command never leaves a project locked.  The holder's PID and
command are written next to the lock (:data:`OWNER_FILE`) for that message only.

Within one process the lock is re-entrant for the thread that holds it (a command
that saves the manifest while it holds the lock does not wait for itself); another
thread of the same process waits like another process would.
"""

from __future__ import annotations

import contextlib
import json
import os
import threading
import time
from pathlib import Path

from aamcore.errors import ProjectError

LOCK_FILE = ".aamcore.lock"
#: Held by long background work that writes through temporary files while other
#: writers go on (a batch): no one sweeps temporary files while it is held.
WORK_FILE = ".aamcore.work.lock"
OWNER_FILE = ".aamcore.lock.owner"

#: Seconds a second writer waits before giving up (``AAMCORE_LOCK_TIMEOUT`` overrides).
DEFAULT_TIMEOUT = 5.0


class ProjectBusyError(ProjectError):
    """Another process (or thread) is writing into the project."""


_registry: dict = {}  # real root -> _Held
_registry_guard = threading.Lock()


class _Held:
    def __init__(self, lock, thread: int, command: str):
        self.lock = lock
        self.thread = thread
        self.command = command
        self.depth = 1


def default_timeout() -> float:
    try:
        return float(os.environ.get("AAMCORE_LOCK_TIMEOUT", DEFAULT_TIMEOUT))
    except ValueError:
        return DEFAULT_TIMEOUT


def _read_owner(path) -> dict | None:
    try:
        data = json.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) else None


def owner(root) -> dict | None:
    """``{"pid", "command", "since"}`` of the lock's last holder, or None."""
    return _read_owner(Path(root) / OWNER_FILE)


def _busy_message(root, waited: float) -> str:
    info = owner(root) or {}
    pid, command = info.get("pid"), info.get("command")
    who = f"PID {pid}" if isinstance(pid, int) else "another process"
    what = f" ({command})" if isinstance(command, str) and command else ""
    return f"{root}: project in use by {who}{what}; waited {waited:g} s, try again when it has finished"


def is_held(root) -> bool:
    """Whether this process holds the lock of ``root`` (in any thread)."""
    with _registry_guard:
        return os.path.realpath(root) in _registry


@contextlib.contextmanager
def writing(root, command: str = "aamcore", timeout: float | None = None):
    """Hold the project's write lock for the duration of the block.

    Parameters
    ----------
    root : Path
        The project folder.
    command : str
        What is writing, shown to a writer that has to wait (``"run"``, ``"gui"``...).
    timeout : float, optional
        Seconds to wait for another writer (default :func:`default_timeout`);
        0 tries once.

    Raises
    ------
    ProjectBusyError
        When another writer still holds the lock after ``timeout`` seconds.
    ProjectError
        When the lock file cannot be created (a read-only project).
    """
    import filelock

    key = os.path.realpath(root)
    me = threading.get_ident()
    with _registry_guard:
        held = _registry.get(key)
        if held is not None and held.thread == me:
            held.depth += 1
            reentrant = True
        else:
            reentrant = False
    if reentrant:
        assert held is not None
        try:
            yield
        finally:
            with _registry_guard:
                held.depth -= 1
        return

    timeout = default_timeout() if timeout is None else float(timeout)
    lock = filelock.FileLock(str(Path(root) / LOCK_FILE))
    t0 = time.monotonic()
    try:
        lock.acquire(timeout=timeout, poll_interval=0.05)
    except filelock.Timeout:
        raise ProjectBusyError(_busy_message(root, round(time.monotonic() - t0, 1))) from None
    except OSError as e:
        raise ProjectError(f"{root}: cannot take the project's write lock ({e.strerror or e}); "
                           "is the folder read-only?") from None
    try:
        _write_owner(root, command)
        with _registry_guard:
            _registry[key] = _Held(lock, me, command)
        try:
            yield
        finally:
            with _registry_guard:
                _registry.pop(key, None)
            with contextlib.suppress(OSError):
                (Path(root) / OWNER_FILE).unlink()
    finally:
        lock.release()


def try_writing(root, command: str = "aamcore"):
    """Like :func:`writing` with no wait, but yields False instead of raising when busy."""

    @contextlib.contextmanager
    def cm():
        try:
            ctx = writing(root, command, timeout=0)
            ctx.__enter__()
        except ProjectError:
            yield False
            return
        try:
            yield True
        except BaseException as e:
            if not ctx.__exit__(type(e), e, e.__traceback__):
                raise
        else:
            ctx.__exit__(None, None, None)

    return cm()


@contextlib.contextmanager
def working(root, command: str = "aamcore", timeout: float | None = None):
    """Long background work that leaves the project's write lock to others.

    A batch writes its videos through temporary files for minutes; holding the
    write lock all that time would make the editor's every save wait and fail.
    Instead it holds this lock, which only keeps :func:`sweep_allowed` False: no
    ``Project.open`` deletes a temporary file a running job is writing.  It is taken
    while holding the write lock (so no sweep is half-way through), which is then
    let go.  A second piece of such work waits ``timeout`` seconds like a writer.
    """
    import filelock

    with writing(root, command, timeout):
        lock = filelock.FileLock(str(Path(root) / WORK_FILE))
        try:
            lock.acquire(timeout=default_timeout() if timeout is None else float(timeout), poll_interval=0.05)
        except filelock.Timeout:
            raise ProjectBusyError(f"{root}: another batch is running in this project; "
                                   "try again when it has finished") from None
        except OSError as e:
            raise ProjectError(f"{root}: cannot take the project's work lock ({e.strerror or e})") from None
    try:
        yield
    finally:
        lock.release()


def sweep_allowed(root) -> bool:
    """Whether no :func:`working` holder is at work (call it holding the write lock)."""
    import filelock

    path = Path(root) / WORK_FILE
    if not path.exists():
        return True
    lock = filelock.FileLock(str(path))
    try:
        lock.acquire(timeout=0)
    except (filelock.Timeout, OSError):
        return False
    lock.release()
    return True


def _write_owner(root, command: str) -> None:
    # Informational only (the message of a waiting writer): no fsync, no atomic rename.
    text = json.dumps({"pid": os.getpid(), "command": str(command), "since": time.time()})
    with contextlib.suppress(OSError):
        (Path(root) / OWNER_FILE).write_text(text, encoding="utf-8")


class EditorLock:
    """An editor's hold on a project (:func:`hold_editor`); :meth:`release` when it closes."""

    def __init__(self, lock, owner_path: Path | None):
        self._lock, self._owner = lock, owner_path

    def release(self) -> None:
        if self._lock is not None:
            self._lock.release()
            self._lock = None
        if self._owner is not None:
            with contextlib.suppress(OSError):
                self._owner.unlink()
            self._owner = None


def _editor_files(root, folder) -> tuple:
    """The lock and owner files of ``root``'s editor lock in ``folder``: named by a digest
    of the project's real path, so that opening a project writes nothing into it."""
    import hashlib

    key = hashlib.sha256(os.path.realpath(root).encode("utf-8")).hexdigest()[:24]
    return Path(folder) / f"editor-{key}.lock", Path(folder) / f"editor-{key}.owner"


def hold_editor(root, folder, who: str = "curator-gui") -> EditorLock | None:
    """Take the project's editor lock, held until ``release()`` (or the process ends).

    An editor (a GUI window) holds it for as long as it has the project open, so that a
    second window on the same project, in this process or another, can say so: each keeps
    its own undo history, and one could undo over the other's edits.

    Parameters
    ----------
    root : Path
        The project folder.
    folder : Path
        Where the lock files live (the editor's own runtime or cache folder: never the
        project, which opening must not change).

    Returns
    -------
    EditorLock or None
        None when another editor holds it (:func:`editor_owner` tells who).  A folder
        where no lock can be made gives a lock that holds nothing.
    """
    import filelock

    lock_path, owner_path = _editor_files(root, folder)
    try:
        lock_path.parent.mkdir(parents=True, exist_ok=True)
        lock = filelock.FileLock(str(lock_path), is_singleton=False)
        lock.acquire(timeout=0)
    except filelock.Timeout:
        return None
    except OSError:
        return EditorLock(None, None)
    with contextlib.suppress(OSError):
        info = {"pid": os.getpid(), "command": who, "project": str(root), "since": time.strftime("%Y-%m-%d %H:%M:%S")}
        owner_path.write_text(json.dumps(info), encoding="utf-8")
    return EditorLock(lock, owner_path)


def editor_owner(root, folder) -> dict | None:
    """``{"pid", "command", "project", "since"}`` of the editor holding the project, or None."""
    return _read_owner(_editor_files(root, folder)[1])
