"""Clip checksums: the sha256 of a video file, computed once per file state.

The manifest records each clip's sha256 when the clip is added (older manifests get
it lazily, the first time the clip is checked).  A clip whose file no longer has that
checksum was replaced or changed: its tracks, the models trained on it and the
exports made from it are stale (:meth:`aamcore.project.Project.stale_outputs`).

Hashing a large video takes a while, so results are cached per process by the file's
identity and state (device, inode, size, modification time): checking an unchanged
clip twice reads it once.
"""

from __future__ import annotations

import hashlib
import os
import re
import threading

_cache: dict = {}
_guard = threading.Lock()
SHA256_RE = re.compile(r"^[0-9a-f]{64}$")


def _key(path) -> tuple:
    st = os.stat(path)
    return (os.path.realpath(path), st.st_dev, st.st_ino, st.st_size, st.st_mtime_ns)


def file_sha256(path, chunk: int = 1 << 20) -> str:
    """Hex sha256 of a file's content (OSError if it cannot be read)."""
    key = _key(path)
    with _guard:
        hit = _cache.get(key)
    if hit is not None:
        return hit
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while block := f.read(chunk):
            h.update(block)
    digest = h.hexdigest()
    with _guard:
        _cache[key] = digest
    return digest


def cached_sha256(path) -> str | None:
    """The digest :func:`file_sha256` already computed for the file's current state, or None.

    Never reads the file (one ``stat``): callers use it to skip work for a file known to
    be unchanged (``Project.stale_inputs``).
    """
    try:
        key = _key(path)
    except OSError:
        return None
    with _guard:
        return _cache.get(key)
