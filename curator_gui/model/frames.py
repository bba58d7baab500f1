"""Decoded frames for the editor, shared between the UI thread and workers.

Frame switching must feel instant (< 30 ms), and decoding a frame after a seek
costs a GOP's worth of decoding.  The one frame cache is each clip's
:class:`aamcore.io.video.reader.VideoReader` LRU: :class:`FrameCache` holds one
shared reader per clip, the thumbnail worker decodes a whole clip sequentially
(cheap) and :meth:`FrameCache.put` keeps every frame in that clip's reader, so
stepping through the clip afterwards never decodes at all.
"""

from __future__ import annotations

import threading

from aamcore.errors import AamError
from aamcore.io.video.reader import VideoReader


class FrameCache:
    """The shared readers of a project's clips, keyed by ``(subject, clip, index)``.

    Parameters
    ----------
    project : aamcore.project.project.Project
        Where the clips are.
    max_frames : int
        Most frames each clip's reader keeps (a 360x288 RGB frame is 0.3 MB).
    max_bytes : int
        Most bytes of frames each clip's reader keeps: a 1080p frame is 6.2 MB, so 400
        of them would be 2.5 GB; 512 MiB holds a whole GRID clip and ~80 frames of 1080p.
    """

    def __init__(self, project, max_frames: int = 400, max_bytes: int = 512 * 2**20):
        self.project = project
        self.max_frames = int(max_frames)
        self.max_bytes = int(max_bytes)
        self._readers: dict = {}
        self._lock = threading.Lock()

    def reader(self, subject: str, clip: str) -> VideoReader:
        """The shared ``VideoReader`` of a clip (opened once; readers serialise access themselves)."""
        k = (subject, clip)
        with self._lock:
            r = self._readers.get(k)
        if r is None:
            r = VideoReader(self.project.clip_path(subject, clip), cache_size=self.max_frames,
                            cache_bytes=self.max_bytes)
            with self._lock:
                r = self._readers.setdefault(k, r)
        return r

    def get(self, key):
        """Frame ``key`` as (H, W, 3) uint8 RGB; decodes on a miss (may raise VideoError)."""
        subject, clip, index = key
        return self.reader(subject, clip)[index]

    def peek(self, key):
        """Frame ``key`` if cached, else None (never decodes, never raises: a missing video has no frames)."""
        subject, clip, index = key
        try:
            return self.reader(subject, clip).peek(index)
        except AamError:
            return None

    def __contains__(self, key) -> bool:
        return self.peek(key) is not None

    def put(self, key, frame) -> None:
        """Remember a frame decoded elsewhere (read-only, so callers cannot spoil the cache)."""
        subject, clip, index = key
        self.reader(subject, clip).keep(index, frame)

    def close(self) -> None:
        """Close every reader (and so drop the frames)."""
        with self._lock:
            readers, self._readers = list(self._readers.values()), {}
        for r in readers:
            r.close()
