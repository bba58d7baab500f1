"""What every landmark format shares: the in-memory convention, :class:`LandmarkEntry`, and
the checks (:func:`validate_points`, and the reading and writing helpers the format
modules of this package use).

In memory, points are always ``float64`` ``(68, 2)`` ``(x, y)``, 0-based, the
centre of the top-left pixel at ``(0, 0)``.

Every bad input -- unreadable, empty, not UTF-8, invalid XML / JSON,
truncated, wrong point count, non-numeric text, NaN or infinity, points far
outside the image, unknown format -- raises :class:`LandmarkFileError`, whose
message names the file (and the line, where the format has lines) and what
was expected.  Writers check everything before writing and write through
:mod:`aamcore.io.atomic`, so a failed write leaves no file behind.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from aamcore.errors import LandmarkFileError
from aamcore.markup import IBUG68

__all__ = ["N_POINTS", "KINDS", "OUTSIDE_MARGIN", "LandmarkEntry", "validate_points"]

N_POINTS = 68
#: The kinds of entry a multi-frame export tells apart.
KINDS = ("annotation", "tracked")

# How far outside the image a point may lie before it is called implausible,
# as a fraction of the image size (faces cut by the border are legitimate).
OUTSIDE_MARGIN = 0.5

# A plain decimal number.  Python's float() also takes "nan", "inf",
# "1_000" and non-ASCII digits, none of which belong in a landmark file.
_NUMBER = re.compile(r"[+-]?(?:\d+(?:\.\d*)?|\.\d+)(?:[eE][+-]?\d+)?", re.ASCII)
_NON_FINITE = re.compile(r"[+-]?(?:nan|inf|infinity)", re.ASCII | re.IGNORECASE)


@dataclass
class LandmarkEntry:
    """One face's landmarks, with where they came from.

    Attributes
    ----------
    points : ndarray, shape (68, 2)
        ``(x, y)``, 0-based.
    image : str, optional
        Image file name (dlib XML, COCO).
    box : tuple, optional
        Face box ``(left, top, right, bottom)``, right / bottom inclusive.
    clip : str, optional
        Clip name, for frames of a video.
    frame : int, optional
        0-based frame index in ``clip``.
    kind : str
        ``"annotation"`` (made or checked by a person) or ``"tracked"``
        (fitted), so that exports can tell them apart.
    image_size : tuple, optional
        ``(width, height)`` of the image, where the file gives it.
    """

    points: np.ndarray
    image: str | None = None
    box: tuple | None = None
    clip: str | None = None
    frame: int | None = None
    kind: str = "annotation"
    image_size: tuple | None = None

    def __post_init__(self):
        self.points = np.asarray(self.points, dtype=np.float64)


# --------------------------------------------------------------------------
# shared helpers


def _fail(path, message, line=None):
    return LandmarkFileError(path, message, line=line)


def _read_bytes(path) -> bytes:
    try:
        return Path(path).read_bytes()
    except OSError as e:
        raise _fail(path, f"cannot read the file ({e.strerror or e})") from None


def _decode(path, data: bytes, what: str) -> str:
    """UTF-8 text of ``data`` (a BOM is allowed); empty files are errors."""
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError as e:
        line = data[: e.start].count(b"\n") + 1
        raise _fail(path, f"not UTF-8 text (byte 0x{data[e.start]:02x}); expected {what}", line) from None
    if not text.strip():
        raise _fail(path, f"empty file; expected {what}")
    return text


def _number(token: str, path, line, what="a number"):
    if _NUMBER.fullmatch(token):
        return float(token)  # may still overflow to inf: validate_points catches it
    if _NON_FINITE.fullmatch(token):
        raise _fail(path, f"{token!r} is not a finite number; expected {what}", line)
    raise _fail(path, f"{token[:40]!r} is not a number; expected {what}", line)


def _reject_constant(name):
    # json accepts NaN / Infinity, which are not JSON and not coordinates.
    raise ValueError(f"{name} is not a finite number")


def _load_json(path, data: bytes, what: str):
    text = _decode(path, data, what)
    try:
        return json.loads(text, parse_constant=_reject_constant)
    except json.JSONDecodeError as e:
        raise _fail(path, f"invalid JSON ({e.msg}); expected {what}", e.lineno) from None
    except (ValueError, RecursionError) as e:
        # ValueError: NaN / Infinity, or an integer too long to convert.
        raise _fail(path, f"invalid JSON ({str(e)[:80]}); expected {what}") from None


def _numbers(obj, path, where: str, shape_text: str) -> np.ndarray:
    """``obj`` (parsed JSON) as a float array, only if it is all numbers.

    ``np.asarray`` would happily turn strings, booleans or ragged lists into
    something; checking the resulting dtype rejects them without a loop.
    """
    try:
        arr = np.asarray(obj)
    except (ValueError, TypeError, OverflowError):
        arr = None
    if arr is None or arr.dtype.kind not in "iuf":
        raise _fail(path, f"{where} is not an array of numbers; expected {shape_text}")
    return arr.astype(np.float64)


def _check_image_size(path, image_size):
    if image_size is None:
        return None
    try:
        w, h = (float(v) for v in image_size)
    except (TypeError, ValueError, OverflowError):
        w = h = np.nan
    if not (0 < w < np.inf and 0 < h < np.inf):
        raise _fail(path, f"image size {str(image_size)[:40]}; expected (width, height) > 0")
    return w, h


def validate_points(points, path, image_size=None, n_points=N_POINTS, line=None) -> np.ndarray:
    """The checks every reader applies to the points it found.

    Parameters
    ----------
    points : array_like, shape (n_points, 2), or (N, n_points, 2)
        ``(x, y)``, 0-based.  With a leading frame axis, a frame that is all
        NaN is a missing frame and allowed; a partly NaN frame is not.
    path : str or Path
        The file the points came from (named in the error).
    image_size : (width, height), optional
        When given, a point more than ``OUTSIDE_MARGIN`` (50 %) of the image
        size beyond the border is an error.
    n_points : int
        Expected number of points.
    line : int or sequence of int, optional
        Line of the points in the file, or one line per point, so that the
        error names the line of the bad point.

    Returns
    -------
    ndarray, float64
        A copy of the points.

    Raises
    ------
    LandmarkFileError
        Wrong shape, non-finite value, or a point far outside the image.
    """
    try:
        arr = np.array(points, dtype=np.float64)
    except (ValueError, TypeError, OverflowError):
        raise _fail(path, f"points are not numbers; expected {n_points} (x, y) pairs") from None
    if arr.ndim not in (2, 3) or arr.shape[-2:] != (n_points, 2):
        found = arr.shape[-2] if arr.ndim in (2, 3) and arr.shape[-1] == 2 else f"shape {arr.shape}"
        raise _fail(path, f"found {found} points; expected {n_points} (x, y) pairs", _line_of(line, None))
    frames = arr.reshape(-1, n_points, 2)
    finite = np.isfinite(frames).all(axis=2)  # (F, n)
    missing = np.asarray(~np.isfinite(frames).any(axis=(1, 2))) if arr.ndim == 3 else np.zeros(len(frames), bool)
    bad = ~finite & ~missing[:, None]
    if bad.any():
        f, i = np.argwhere(bad)[0]
        raise _fail(path, f"{_where(arr, f, i)} is NaN or infinite; expected finite (x, y)", _line_of(line, i))
    size = _check_image_size(path, image_size)
    if size is not None:
        w, h = size
        mx, my = OUTSIDE_MARGIN * w, OUTSIDE_MARGIN * h
        x, y = frames[..., 0], frames[..., 1]
        with np.errstate(invalid="ignore"):
            out = (x < -mx) | (x > w - 1 + mx) | (y < -my) | (y > h - 1 + my)
        if out.any():
            f, i = np.argwhere(out)[0]
            raise _fail(
                path,
                f"{_where(arr, f, i)} = ({frames[f, i, 0]:.6g}, {frames[f, i, 1]:.6g}) lies far outside the "
                f"{w:g}x{h:g} image; expected points within {OUTSIDE_MARGIN:.0%} of the image size of it",
                _line_of(line, i),
            )
    return arr


def _where(arr, f, i):
    # Points as people number them (iBUG's figure, the GUI: 1-68); frames 0-based, as the CLI.
    return f"frame {f} point {IBUG68.number(i)}" if arr.ndim == 3 else f"point {IBUG68.number(i)}"


def _line_of(line, i):
    if line is None or isinstance(line, (int, np.integer)):
        return None if line is None else int(line)
    if i is None:
        return None
    return int(line[i])


def _finite_points(path, points, what="points", n_points=N_POINTS) -> np.ndarray:
    """Writer-side check: (n, 2) finite, else nothing is written."""
    try:
        arr = np.asarray(points, dtype=np.float64)
    except (ValueError, TypeError):
        raise _fail(path, f"cannot write: {what} are not numbers") from None
    if arr.shape != (n_points, 2):
        raise _fail(path, f"cannot write: {what} have shape {arr.shape}; expected ({n_points}, 2)")
    if not np.isfinite(arr).all():
        raise _fail(path, f"cannot write: {what} hold NaN or infinity; expected finite (x, y)")
    return arr


def _fmt(v: float) -> str:
    # repr() of a float is the shortest text that reads back to the same
    # value: round trips are exact and the files stay readable.
    return repr(float(v))


def _check_entries(path, entries) -> list:
    entries = list(entries)
    for k, e in enumerate(entries):
        if not isinstance(e, LandmarkEntry):
            raise _fail(path, f"cannot write: entry {k} is a {type(e).__name__}; expected LandmarkEntry")
        _finite_points(path, e.points, f"entry {k}'s points")
        if e.kind not in KINDS:
            raise _fail(path, f"cannot write: entry {k} has kind {e.kind!r}; expected one of {KINDS}")
    return entries
