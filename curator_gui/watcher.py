"""Noticing what other processes change in the open project (issue 15).

A user runs ``aamcore import-landmarks`` or ``aamcore track`` in a terminal while the
editor is open, or a batch writes beside it: the editor must show what is on disk, not
what it read an hour ago.  :class:`ProjectWatcher` watches the manifest and the folders
the library writes (annotations, tracks, models, mappings, correspondences) with
Qt's ``QFileSystemWatcher``.  Atomic writes replace files by renaming, which a folder
watch sees; bursts (a whole ``track`` run) are gathered by a short timer.

What the editor itself writes also moves those files.  So a change only counts when
the folders' *signature* (names, sizes and times of their files) differs from the one
taken after the editor's own last write (:meth:`ProjectWatcher.mark_own`), and the
manifest only when its content differs from the project in memory
(:meth:`aamcore.project.project.Project.refresh` merges it in, keeping what this
process changed).
"""

from __future__ import annotations

import os
from pathlib import Path

from PySide6.QtCore import QFileSystemWatcher, QObject, QTimer, Signal

from aamcore.project.project import MANIFEST

#: Folders (relative to the project) whose files the editor shows.
WATCHED = ("annotations", "tracks", "models", "mappings", "correspondence")
#: Quiet time before a burst of changes is looked at, in ms.
SETTLE_MS = 400


def folders(root: Path) -> list:
    """The watched folders of a project that exist now (a clip's annotation folder included)."""
    out = []
    for name in WATCHED:
        top = root / name
        if not top.is_dir():
            continue
        out.append(top)
        if name == "annotations":  # annotations/<subject>/<clip>/NNNNN.pts: two levels down
            for sub in (p for p in top.iterdir() if p.is_dir()):
                out.append(sub)
                out.extend(p for p in sub.iterdir() if p.is_dir())
    return out


def signature(root: Path) -> dict:
    """``{path: (size, mtime_ns)}`` of the files in the watched folders (no file is read)."""
    sig = {}
    for folder in folders(root):
        try:
            with os.scandir(folder) as it:
                for e in it:
                    if e.is_file(follow_symlinks=False) and not e.name.startswith("."):
                        st = e.stat(follow_symlinks=False)
                        sig[e.path] = (st.st_size, st.st_mtime_ns)
        except OSError:  # a folder removed in the meantime: its files are gone
            continue
    return sig


class ProjectWatcher(QObject):
    """Emits ``manifest_changed`` and ``files_changed`` for changes made by other processes."""

    manifest_changed = Signal()
    files_changed = Signal()

    def __init__(self, parent=None):
        super().__init__(parent)
        self.project = None
        self._fs = QFileSystemWatcher(self)
        self._fs.fileChanged.connect(self._poke)
        self._fs.directoryChanged.connect(self._poke)
        self._timer = QTimer(self)
        self._timer.setSingleShot(True)
        self._timer.setInterval(SETTLE_MS)
        self._timer.timeout.connect(self.check)
        self._sig: dict = {}
        #: ``busy() -> bool``: True while the editor's own work writes into the project (a
        #: rebuild, a build, training, an export). A check waits until it has ended and the
        #: editor has taken its signature: the editor's own rebuild was reported as
        #: "what another program changed".
        self.busy = lambda: False

    def watch(self, project) -> None:
        """Watch ``project`` (None: stop watching)."""
        self._timer.stop()
        paths = self._fs.files() + self._fs.directories()
        if paths:
            self._fs.removePaths(paths)
        self.project = project
        if project is not None:
            self._rewatch()
            self._sig = signature(project.root)

    def mark_own(self) -> None:
        """The editor has just written into the project: what is on disk now is known."""
        if self.project is not None:
            self._rewatch()
            self._sig = signature(self.project.root)

    def _rewatch(self) -> None:
        # A replaced file (atomic write) or a new folder is a new path to watch.
        root = self.project.root
        want = [str(root), str(root / MANIFEST)] + [str(p) for p in folders(root)]
        have = set(self._fs.files()) | set(self._fs.directories())
        new = [p for p in want if p not in have and os.path.exists(p)]
        if new:
            self._fs.addPaths(new)

    def _poke(self, _path: str) -> None:
        self._timer.start()  # (re)started: look once the burst is over

    def check(self) -> None:
        """Compare the disk with what the editor knows; emit what changed."""
        if self.project is None:
            return
        if self.busy():
            self._timer.start()  # look again once the editor's own writing is over
            return
        self._rewatch()
        manifest = self.project.refresh()
        sig = signature(self.project.root)
        files = sig != self._sig
        self._sig = sig
        if manifest:
            self.manifest_changed.emit()
        elif files:
            self.files_changed.emit()
