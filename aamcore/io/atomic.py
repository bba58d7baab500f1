"""Atomic file writes: a temporary file in the same folder, fsync, then rename.

A reader (or a crash) only ever sees the old content or the new one, never a
half-written file: ``os.replace`` is atomic on POSIX and Windows when source
and destination are on the same file system, which a sibling temp file is.
"""

from __future__ import annotations

import io
import json
import os
import tempfile
from pathlib import Path

import numpy as np


def _fsync_dir(folder: Path) -> None:
    # The rename itself lives in the directory entry: sync it too so that it
    # survives a power cut.  Not possible on Windows; harmless to skip there.
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def atomic_write_bytes(path, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically.

    Parameters
    ----------
    path : str or Path
        Destination; its folder is created if needed.
    data : bytes
        The whole new content.

    Returns
    -------
    Path
        The destination path.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise
    _fsync_dir(path.parent)
    return path


def atomic_write_text(path, text: str) -> Path:
    """Write UTF-8 ``text`` to ``path`` atomically."""
    return atomic_write_bytes(path, text.encode("utf-8"))


def atomic_write_json(path, obj) -> Path:
    """Write ``obj`` as indented JSON to ``path`` atomically."""
    return atomic_write_text(path, json.dumps(obj, indent=2, sort_keys=False) + "\n")


def npz_bytes(compress: bool = True, **arrays) -> bytes:
    """The bytes of an ``.npz`` archive of ``arrays``, reproducibly.

    ``np.savez`` stamps each member with the current time, so saving the same
    arrays twice gives different files; here every member gets a fixed date,
    so the same content gives the same bytes (the demo project is rebuilt
    byte for byte, and git sees no spurious change).
    """
    import zipfile

    buf = io.BytesIO()
    method = zipfile.ZIP_DEFLATED if compress else zipfile.ZIP_STORED
    with zipfile.ZipFile(buf, "w", compression=method) as zf:
        for name, value in arrays.items():
            info = zipfile.ZipInfo(f"{name}.npy", date_time=(1980, 1, 1, 0, 0, 0))
            info.compress_type = method
            member = io.BytesIO()
            np.lib.format.write_array(member, np.asanyarray(value), allow_pickle=False)
            zf.writestr(info, member.getvalue())
    return buf.getvalue()


def atomic_save_npz(path, compress: bool = True, **arrays) -> Path:
    """Save arrays as an ``.npz`` archive atomically (readable by ``np.load``).

    Parameters
    ----------
    path : str or Path
        Destination.
    compress : bool
        Deflate the members (default).
    **arrays
        Named arrays to store; object arrays are refused (no pickles on disk).
    """
    return atomic_write_bytes(path, npz_bytes(compress, **arrays))
