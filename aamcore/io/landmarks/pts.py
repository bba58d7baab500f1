"""iBUG / 300-W ``.pts`` landmark files.

A ``version: 1`` / ``n_points: 68`` header, then ``{``, one ``x y`` line per point, ``}``.
Coordinates on disk are 1-based (as 300-W and menpo have them): 1 is subtracted on read,
added on write.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from aamcore.io.atomic import atomic_write_text
from aamcore.io.landmarks.validation import (
    N_POINTS,
    _decode,
    _fail,
    _finite_points,
    _fmt,
    _number,
    _read_bytes,
    validate_points,
)

__all__ = ["read_pts", "write_pts"]

_PTS_WHAT = "an iBUG .pts file ('version: 1', 'n_points: 68', '{', 68 lines 'x y', '}')"


def read_pts(path, image_size=None, n_points=N_POINTS) -> np.ndarray:
    """Read an iBUG ``.pts`` file.

    Parameters
    ----------
    path : str or Path
    image_size : (width, height), optional
        Reject points far outside this image (see :func:`validate_points`).
    n_points : int
        Number of points expected.

    Returns
    -------
    ndarray, shape (n_points, 2)
        ``(x, y)``, 0-based (1 subtracted from the file's values).

    Raises
    ------
    LandmarkFileError
        Names the file and line.
    """
    text = _decode(path, _read_bytes(path), _PTS_WHAT)
    # split("\n") rather than splitlines(): the latter also breaks at \x0c,
    # \x1c, U+2028..., which would make the reported line numbers wrong.
    lines = [ln.rstrip("\r") for ln in text.split("\n")]
    if lines[-1] == "":
        lines.pop()  # the newline ending the last line does not start another
    header = {}
    k = 0
    while k < len(lines) and lines[k].strip() != "{":
        s = lines[k].strip()
        if s:
            key, sep, value = s.partition(":")
            if not sep:
                raise _fail(path, f"unexpected {s[:40]!r} in the header; expected 'key: value' lines, then '{{'", k + 1)
            header[key.strip().lower()] = (value.strip(), k + 1)
        k += 1
    if k == len(lines):
        raise _fail(path, "no '{' opening the points (truncated?); expected " + _PTS_WHAT, len(lines))
    if "n_points" not in header:
        raise _fail(path, "the header has no 'n_points:' line; expected " + _PTS_WHAT, k + 1)
    if "version" in header and header["version"][0] != "1":
        raise _fail(path, f"version {header['version'][0][:20]!r}; expected version 1", header["version"][1])
    value, hline = header["n_points"]
    if not value.isascii() or not value.isdigit():
        raise _fail(path, f"n_points {value[:20]!r} is not a whole number; expected {n_points}", hline)
    if int(value) != n_points:
        raise _fail(path, f"n_points is {int(value)}; expected {n_points}", hline)

    xy, where = [], []
    k += 1
    while k < len(lines) and lines[k].strip() != "}":
        tokens = lines[k].split()
        if tokens:
            if len(tokens) != 2:
                raise _fail(path, f"{len(tokens)} values on a point line; expected two numbers 'x y'", k + 1)
            xy.append([_number(t, path, k + 1, "two numbers 'x y'") for t in tokens])
            where.append(k + 1)
            if len(xy) > n_points:
                raise _fail(path, f"more than {n_points} points; expected {n_points} then '}}'", k + 1)
        k += 1
    if k == len(lines):
        raise _fail(path, f"file ends after {len(xy)} points without '}}' (truncated?); expected {n_points}",
                    len(lines))
    if len(xy) != n_points:
        raise _fail(path, f"found {len(xy)} points; expected {n_points}", k + 1)
    for j in range(k + 1, len(lines)):
        if lines[j].strip():
            raise _fail(path, f"unexpected {lines[j].strip()[:40]!r} after '}}'; expected the end of the file", j + 1)
    points = np.asarray(xy, dtype=np.float64) - 1.0
    return validate_points(points, path, image_size, n_points, line=where)


def write_pts(path, points) -> Path:
    """Write ``points`` ``(n, 2)`` (0-based ``(x, y)``) as an iBUG ``.pts`` file (1-based)."""
    n = np.shape(points)[0] if np.ndim(points) == 2 else N_POINTS
    arr = _finite_points(path, points, n_points=n) + 1.0
    body = "\n".join(f"{_fmt(x)} {_fmt(y)}" for x, y in arr)
    return atomic_write_text(path, f"version: 1\nn_points: {len(arr)}\n{{\n{body}\n}}\n")
