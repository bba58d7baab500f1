"""The annotations and tracks of a project, as the editor sees them.

:class:`AnnotationStore` is a thin, cached layer over :class:`aamcore.project.project.Project`:
every write goes straight to ``Project.set_annotation`` (atomic on disk), so what the
store holds is always what a reopened project shows.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import numpy as np

from aamcore.errors import VideoError
from aamcore.fitting.tracking import Track
from aamcore.project.project import StaleClipError
from aamcore.project.store import load_track

#: Annotation states of a frame, as the browser shows them (LOST: tracked, but the tracker lost the face).
ANNOTATED, TRACKED, NONE, LOST = "annotated", "tracked", "none", "lost"


class FrameKey(NamedTuple):
    """One frame of a project: ``(subject, clip, index)``, index 0-based."""

    subject: str
    clip: str
    index: int

    def __str__(self) -> str:
        return f"{self.subject}/{self.clip}:{self.index}"


class AnnotationStore:
    """Cached access to a project's annotations and tracks.

    Parameters
    ----------
    project : aamcore.project.project.Project
        The open project.

    Notes
    -----
    ``listeners`` are called as ``listener(key)`` after every change of an
    annotation (set or deleted), whoever made it: the browser redraws the
    frame's state from there.
    """

    def __init__(self, project):
        self.project = project
        self._indices: dict[tuple, set] = {}
        self._tracks: dict[tuple, tuple] = {}  # (subject, clip) -> (mtime, Track | None)
        self.listeners: list[Callable[[FrameKey], None]] = []

    def forget(self) -> None:
        """Drop the caches: files changed behind the store's back (the CLI, a pipeline step)."""
        self._indices.clear()
        self._tracks.clear()

    # ------------------------------------------------------------ annotations
    def annotated_indices(self, subject: str, clip: str) -> list:
        """Sorted indices of a clip's annotated frames (cached; the store is the only writer)."""
        k = (subject, clip)
        if k not in self._indices:
            self._indices[k] = set(self.project.annotated_indices(subject, clip))
        return sorted(self._indices[k])

    def is_annotated(self, key: FrameKey) -> bool:
        """Whether the frame carries a user annotation."""
        self.annotated_indices(key.subject, key.clip)
        return key.index in self._indices[(key.subject, key.clip)]

    def annotation(self, key: FrameKey):
        """The frame's annotation, (68, 2), or None."""
        if not self.is_annotated(key):
            return None
        return self.project.annotation(*key)

    def annotated_count(self, subject: str) -> int:
        """How many frames of ``subject`` are annotated, over all its clips (cached)."""
        return sum(len(self.annotated_indices(subject, c)) for c in self.project.clip_names(subject))

    def set(self, key: FrameKey, points) -> None:
        """Store the frame's annotation (atomically, through the project) and notify."""
        self.project.set_annotation(key.subject, key.clip, key.index, np.asarray(points, dtype=float))
        self.known(key, True)

    def delete(self, key: FrameKey) -> None:
        """Remove the frame's annotation (if any) and notify."""
        self.project.delete_annotation(key.subject, key.clip, key.index)
        self.known(key, False)

    def known(self, key: FrameKey, annotated: bool) -> None:
        """The frame's annotation was written (or removed) by someone else, e.g. an import
        through ``aamcore``: update the cache and notify, writing nothing."""
        self.annotated_indices(key.subject, key.clip)
        indices = self._indices[(key.subject, key.clip)]
        if annotated:
            indices.add(key.index)
        else:
            indices.discard(key.index)
        self._notify(key)

    def _notify(self, key: FrameKey) -> None:
        for f in list(self.listeners):
            f(key)

    # ------------------------------------------------------------ tracks
    def track(self, subject: str, clip: str) -> Track | None:
        """The clip's :class:`aamcore.fitting.tracking.Track`, or None; re-read when the file changes on disk.

        A broken track file raises :class:`aamcore.errors.FileFormatError`.  A track made
        from an older version of the clip's video (the file changed or cannot be read
        now) is None: it is never shown as this video's (the window reports the clip
        once, as "changed").
        """
        path = self.project.track_path(subject, clip)
        try:
            mtime = path.stat().st_mtime_ns
        except OSError:
            self._tracks.pop((subject, clip), None)
            return None
        cached = self._tracks.get((subject, clip))
        if cached is not None and cached[0] == mtime:
            return cached[1]
        try:
            t = load_track(self.project, subject, clip)
        except (StaleClipError, VideoError):
            self._tracks.pop((subject, clip), None)
            return None
        self._tracks[(subject, clip)] = (mtime, t)
        return t

    def lost_count(self, subject: str, clip: str) -> int | None:
        """How many frames of the clip's track are lost (None: not tracked)."""
        t = self.track(subject, clip)
        return None if t is None else int(np.count_nonzero(t.lost))

    def tracked_points(self, key: FrameKey):
        """The frame's fitted points from the clip's track, or None."""
        t = self.track(key.subject, key.clip)
        if t is None or not t.usable(key.index):
            return None
        return t.points[key.index].copy()

    def state(self, key: FrameKey) -> str:
        """``"annotated"``, ``"tracked"``, ``"lost"`` or ``"none"``."""
        if self.is_annotated(key):
            return ANNOTATED
        t = self.track(key.subject, key.clip)
        if t is not None and t.usable(key.index):
            return TRACKED
        if t is not None and 0 <= key.index < len(t.lost) and t.lost[key.index]:
            return LOST
        return NONE

    def states(self, subject: str, clip: str) -> list:
        """The state of every frame of a clip (one call for the frame strip)."""
        n = self.project.clip(subject, clip).n_frames
        ann = set(self.annotated_indices(subject, clip))
        t = self.track(subject, clip)
        out = []
        for i in range(n):
            if i in ann:
                out.append(ANNOTATED)
            elif t is not None and t.usable(i):
                out.append(TRACKED)
            elif t is not None and i < len(t.lost) and t.lost[i]:
                out.append(LOST)
            else:
                out.append(NONE)
        return out

    # ------------------------------------------------------------ navigation helpers
    def frame_ids(self, subject: str) -> list:
        """Every frame of a subject as :class:`FrameKey`, clips by name."""
        return [FrameKey(subject, c, i) for c, i in self.project.frame_ids(subject)]

    def previous_annotated(self, key: FrameKey):
        """The nearest annotated frame before ``key`` in the subject's frame order, or None.

        Frame order is the clips by name, then index, so frame 0 of a new clip
        copies from the previous clip's last annotation.
        """
        clips = self.project.clip_names(key.subject)
        ci = clips.index(key.clip)
        before = [i for i in self.annotated_indices(key.subject, key.clip) if i < key.index]
        if before:
            return FrameKey(key.subject, key.clip, before[-1])
        for c in reversed(clips[:ci]):
            idx = self.annotated_indices(key.subject, c)
            if idx:
                return FrameKey(key.subject, c, idx[-1])
        return None

    def next_unannotated(self, key: FrameKey):
        """The next frame after ``key`` without an annotation (wrapping round the subject), or None."""
        frames = self.frame_ids(key.subject)
        start = frames.index(FrameKey(*key))
        for k in frames[start + 1 :] + frames[: start + 1]:
            if not self.is_annotated(k):
                return k
        return None
