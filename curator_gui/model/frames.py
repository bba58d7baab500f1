"""Decoded frames for the editor, shared between the UI thread and workers.

Frame switching must feel instant (< 30 ms), and decoding a frame after a seek
costs a GOP's worth of decoding.  So the GUI keeps its own bounded LRU of decoded
frames on top of each ``aamcore.io.video.reader.VideoReader``'s cache: the thumbnail worker
decodes a whole clip sequentially (cheap) and puts every frame here, so that
stepping through the clip afterwards never decodes at all.
"""

from __future__ import annotations

import threading
from collections import OrderedDict


class FrameCache:
    """Thread-safe LRU of decoded frames, keyed by ``(subject, clip, index)``.

    Parameters
    ----------
    project : aamcore.project.project.Project
        Where the clips are.
    max_frames : int
        Most frames kept (a 360x288 RGB frame is 0.3 MB).
    """

    def __init__(self, project, max_frames: int = 400):
        self.project = project
        self.max_frames = int(max_frames)
        self._frames: OrderedDict = OrderedDict()
        self._readers: dict = {}
        self._lock = threading.Lock()
        self.hits = 0
        self.misses = 0

    def reader(self, subject: str, clip: str):
        """The shared ``VideoReader`` of a clip (opened once; readers serialise access themselves)."""
        from aamcore.io.video.reader import VideoReader

        k = (subject, clip)
        with self._lock:
            r = self._readers.get(k)
        if r is None:
            r = VideoReader(self.project.clip_path(subject, clip), cache_size=64)
            with self._lock:
                r = self._readers.setdefault(k, r)
        return r

    def get(self, key):
        """Frame ``key`` as (H, W, 3) uint8 RGB; decodes on a miss (may raise VideoError)."""
        key = tuple(key)
        with self._lock:
            f = self._frames.get(key)
            if f is not None:
                self._frames.move_to_end(key)
                self.hits += 1
                return f
            self.misses += 1
        f = self.reader(key[0], key[1])[key[2]]
        self.put(key, f)
        return f

    def peek(self, key):
        """Frame ``key`` if cached, else None (never decodes)."""
        with self._lock:
            return self._frames.get(tuple(key))

    def __contains__(self, key) -> bool:
        with self._lock:
            return tuple(key) in self._frames

    def put(self, key, frame) -> None:
        """Remember a decoded frame (read-only, so callers cannot spoil the cache)."""
        frame.setflags(write=False)
        with self._lock:
            self._frames[tuple(key)] = frame
            self._frames.move_to_end(tuple(key))
            while len(self._frames) > self.max_frames:
                self._frames.popitem(last=False)

    def close(self) -> None:
        """Close every reader and drop the frames."""
        with self._lock:
            readers, self._readers = list(self._readers.values()), {}
            self._frames.clear()
        for r in readers:
            r.close()
