"""Atomic file writes: a temporary file in the same folder, fsync, then rename.

A reader (or a crash) only ever sees the old content or the new one, never a
half-written file: ``os.replace`` is atomic on POSIX and Windows when source
and destination are on the same file system, which a sibling temp file is.

The temporary file is named ``.<name>.<random>`` + :data:`TEMP_SUFFIX`, so that one
left behind by a killed process is recognised and removed
(:func:`remove_stale_temps`, called when a project opens).  The new file gets the
permissions a plain ``open(path, "w")`` would give: those of the file it replaces,
or ``0o666`` less the umask for a new one (not ``mkstemp``'s ``0o600``, which made a
team's shared project unreadable to the others).
"""

from __future__ import annotations

import contextlib
import errno
import io
import json
import os
import re
import shutil
import stat
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

#: Suffix of every temporary file of an atomic write (and of a clip being copied in).
TEMP_SUFFIX = ".aamtmp"
# Temporary names: ours (".<name>.<random>.aamtmp"), and those of earlier versions
# (".<name>.<8 random>.tmp" from mkstemp, ".<clip file>.tmp" while copying a clip).
_TEMP_RE = re.compile(r"^\..+(\.aamtmp|\.[A-Za-z0-9_]{8}\.tmp|\.(mpg|mp4|avi|mov|mkv|webm)\.tmp)$", re.IGNORECASE)
_umask_guard = threading.Lock()


def current_umask() -> int:
    """The process's umask, read without changing it where the system allows."""
    try:
        with open("/proc/self/status", encoding="ascii") as f:
            for line in f:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    with _umask_guard:  # elsewhere: set and restore (briefly process-wide)
        mask = os.umask(0o022)
        os.umask(mask)
    return mask


def plain_write_mode(path) -> int:
    """The permission bits ``open(path, "w")`` would leave ``path`` with."""
    try:
        st = os.lstat(path)
    except OSError:
        return 0o666 & ~current_umask()
    if stat.S_ISREG(st.st_mode):
        return stat.S_IMODE(st.st_mode)
    return 0o666 & ~current_umask()


def is_temp_name(name: str) -> bool:
    """Whether a file name is that of an atomic write's temporary file."""
    return _TEMP_RE.match(name) is not None


def remove_stale_temps(root, min_age: float = 0.0) -> list:
    """Remove the temporary files that killed writers left under ``root``.

    Only files named as :func:`is_temp_name` recognises, only regular files (not
    symlinks), not following symlinked folders, and only those at least
    ``min_age`` seconds old.  The caller makes sure no writer is running (it holds
    the project's lock).  Returns the paths removed.
    """
    removed = []
    now = time.time()
    for folder, dirs, files in os.walk(root, followlinks=False):
        dirs[:] = [d for d in dirs if not os.path.islink(os.path.join(folder, d))]
        for name in files:
            if not is_temp_name(name):
                continue
            path = os.path.join(folder, name)
            try:
                st = os.lstat(path)
                if not stat.S_ISREG(st.st_mode) or now - st.st_mtime < min_age:
                    continue
                os.unlink(path)
            except OSError:
                continue
            removed.append(Path(path))
    return removed


def fsync_dir(folder: Path) -> None:
    """Sync a folder's entries, so that renames in it survive a power cut (best effort).

    A rename lives in the directory entry, not in the file: the file's own fsync does
    not cover it.  Not possible on Windows; harmless to skip there.
    """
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


@contextlib.contextmanager
def _replacing(path):
    """A binary file to write ``path``'s new content into; it replaces ``path`` on success.

    The content goes to a temporary sibling (``.<name>.<random>`` + TEMP_SUFFIX) with the
    permissions of a plain write, is synced, and is renamed over ``path``; on any error
    the temporary file is removed and ``path`` keeps its old content.
    """
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except FileExistsError as e:  # mkdir's word for "a file stands where the folder should be"
        raise NotADirectoryError(errno.ENOTDIR, "Not a directory", e.filename or str(path.parent)) from None
    try:
        mode = plain_write_mode(path)
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=TEMP_SUFFIX)
    except OSError as e:
        raise _naming(e, path) from None
    try:
        with os.fdopen(fd, "wb") as f:
            if hasattr(os, "fchmod"):
                os.fchmod(f.fileno(), mode)
            yield f
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException as e:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        if isinstance(e, OSError):
            raise _naming(e, path) from None
        raise
    fsync_dir(path.parent)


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
    with _replacing(path) as f:
        f.write(data)
    return Path(path)


def atomic_copy(source, path, chunk: int = 1 << 20) -> Path:
    """Copy the file ``source`` to ``path`` atomically, streamed in ``chunk``-byte pieces.

    For files too large to hold in memory (a video clip): the copy never holds more than
    one chunk, and ``path`` is the old file or the whole copy, never part of it.

    Parameters
    ----------
    source : str or Path
        The file to copy (read in binary).
    path : str or Path
        Destination; its folder is created if needed.
    chunk : int
        Bytes read and written at a time.

    Returns
    -------
    Path
        The destination path.
    """
    with open(source, "rb") as src, _replacing(path) as f:
        shutil.copyfileobj(src, f, chunk)
    return Path(path)


def _naming(e: OSError, path: Path) -> OSError:
    """``e`` as the same kind of OSError naming ``path``: a full disk fails a write on an
    open file (no file name), a read-only folder fails on a random temporary name; the
    user needs the file that could not be written."""
    if e.errno is None:
        return e
    return OSError(e.errno, e.strerror, str(path))  # OSError(errno, ...) picks the subclass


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
