"""Readers and writers of landmark files.

Formats
-------
``pts``
    iBUG / 300-W ``.pts``: a ``version: 1`` / ``n_points: 68`` header, then
    ``{``, one ``x y`` line per point, ``}``.  Coordinates on disk are 1-based
    (as 300-W and menpo have them): 1 is subtracted on read, added on write.
``ljson``
    menpo LJSON, versions 1, 2 and 3.  Points on disk are ``[y, x]``, 0-based.
    Written as version 3 (the structure of menpo's ``lenna.ljson``) with the
    groups and drawing lines of :data:`aamcore.markup.IBUG68`.
``dlib_xml``
    dlib imglab XML: ``<dataset><images><image file= width= height=>
    <box top= left= width= height=><part name='00' x= y=/>...``.  dlib stores
    integer pixels (its reader accepts nothing else), so points are rounded
    on write.  A box is ``(left, top, right, bottom)`` with dlib's inclusive
    right/bottom (``right = left + width - 1``).
``track_json``
    the landmark-track JSON of ``shared/data/README.md``: one clip, every
    frame (``points`` is ``n_frames x 68 x [x, y]``, 0-based).
``csv``
    one row per frame: ``clip, frame, kind, x0, y0, ..., x67, y67``.
``coco``
    COCO keypoints JSON: ``images``, ``annotations`` (``keypoints`` =
    ``[x, y, v] * 68``, ``v = 2``) and one category ``face`` with the iBUG-68
    point names and a 1-based skeleton.  Keypoints are pixel indices (the
    convention detectron2 documents for COCO), so they are written unshifted.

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

import csv
import io
import json
import re
from dataclasses import dataclass
from pathlib import Path
from xml.parsers import expat
from xml.sax.saxutils import quoteattr

import numpy as np

from aamcore.errors import LandmarkFileError
from aamcore.io.atomic import atomic_write_text
from aamcore.markup import IBUG68

__all__ = [
    "LandmarkEntry",
    "LandmarkTrack",
    "KINDS",
    "FORMATS",
    "validate_points",
    "read_pts",
    "write_pts",
    "read_ljson",
    "write_ljson",
    "read_dlib_xml",
    "write_dlib_xml",
    "read_track_json",
    "write_track_json",
    "write_coco",
    "read_coco",
    "write_csv",
    "read_csv",
    "detect_format",
    "read_landmarks",
]

N_POINTS = 68
#: The kinds of entry a multi-frame export tells apart.
KINDS = ("annotation", "tracked")
#: What :func:`detect_format` can return.
FORMATS = ("pts", "ljson", "dlib_xml", "track_json", "csv", "coco")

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


@dataclass
class LandmarkTrack:
    """Every frame of one clip (the landmark-track JSON).

    Attributes
    ----------
    clip : str
    points : ndarray, shape (N, 68, 2)
        ``(x, y)``, 0-based; a frame given as ``null`` is all NaN.
    fps : float or None
    width, height : int or None
    boxes : ndarray, shape (N, 4), or None
        ``(left, top, right, bottom)`` per frame, NaN where missing.
    sha256 : str or None
        Of the video file.
    """

    clip: str
    points: np.ndarray
    fps: float | None = None
    width: int | None = None
    height: int | None = None
    boxes: np.ndarray | None = None
    sha256: str | None = None

    @property
    def n_frames(self) -> int:
        """Number of frames."""
        return len(self.points)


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
    return f"frame {f} point {i}" if arr.ndim == 3 else f"point {i}"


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


# --------------------------------------------------------------------------
# iBUG .pts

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


# --------------------------------------------------------------------------
# menpo LJSON

_LJSON_WHAT = "a menpo LJSON file with a group of 68 [y, x] points"


def _ljson_groups(path, doc):
    """(name, points-object) pairs of an LJSON document of any version."""
    if not isinstance(doc, dict):
        raise _fail(path, f"the top level is not an object; expected {_LJSON_WHAT}")
    version = doc.get("version")
    groups = doc.get("groups")
    if version == 1 or (version is None and isinstance(groups, list)):
        if not isinstance(groups, list):
            raise _fail(path, f"'groups' is not a list; expected {_LJSON_WHAT} (version 1)")
        # Version 1 splits one point cloud into labelled groups of {"point": [y, x]}.
        pts = []
        for g in groups:
            lms = g.get("landmarks") if isinstance(g, dict) else None
            if not isinstance(lms, list) or not all(isinstance(p, dict) and "point" in p for p in lms):
                raise _fail(path, f"a group is not a list of {{'point': [y, x]}}; expected {_LJSON_WHAT}")
            pts += [p["point"] for p in lms]
        return [("groups", pts)]
    if version == 2 or (version is None and "landmarks" in doc):
        lms = doc.get("landmarks")
        if not isinstance(lms, dict) or "points" not in lms:
            raise _fail(path, f"no 'landmarks.points'; expected {_LJSON_WHAT} (version 2)")
        return [("landmarks", lms["points"])]
    if version == 3 or (version is None and isinstance(groups, dict)):
        if not isinstance(groups, dict) or not groups:
            raise _fail(path, f"'groups' is not a non-empty object; expected {_LJSON_WHAT} (version 3)")
        out = []
        for name, g in groups.items():
            lms = g.get("landmarks") if isinstance(g, dict) else None
            if not isinstance(lms, dict) or "points" not in lms:
                raise _fail(path, f"group {name[:40]!r} has no 'landmarks.points'; expected {_LJSON_WHAT}")
            out.append((f"groups.{name}", lms["points"]))
        return out
    raise _fail(path, f"LJSON version {str(version)[:20]!r}; expected 1, 2 or 3")


def read_ljson(path, image_size=None, n_points=N_POINTS) -> np.ndarray:
    """Read a menpo LJSON file (versions 1-3).

    With several groups (version 3, e.g. ``LJSON`` and ``pupils`` in menpo's
    ``lenna.ljson``) the first group holding ``n_points`` points is read.

    Returns
    -------
    ndarray, shape (n_points, 2)
        ``(x, y)``, 0-based (swapped from the file's ``[y, x]``).

    Raises
    ------
    LandmarkFileError
    """
    doc = _load_json(path, _read_bytes(path), _LJSON_WHAT)
    groups = _ljson_groups(path, doc)
    sizes = []
    for name, pts in groups:
        n = len(pts) if isinstance(pts, list) else -1
        sizes.append(f"{name} ({n if n >= 0 else 'not a list'})")
        if n != n_points:
            continue
        if any(p is None or (isinstance(p, list) and None in p) for p in pts):
            raise _fail(path, f"{name} has null (missing) points; expected {n_points} [y, x] pairs")
        yx = _numbers(pts, path, f"{name}.landmarks.points", f"{n_points} [y, x] pairs")
        if yx.shape != (n_points, 2):
            raise _fail(path, f"{name} points have shape {yx.shape}; expected {n_points} [y, x] pairs")
        return validate_points(yx[:, ::-1], path, image_size, n_points)
    raise _fail(path, f"no group of {n_points} points (found {', '.join(sizes)}); expected menpo LJSON with one")


def write_ljson(path, points, group="LJSON") -> Path:
    """Write 68 points as menpo LJSON version 3 (``[y, x]``), iBUG-68 labels and lines.

    Parameters
    ----------
    path : str or Path
    points : array_like, shape (68, 2)
        ``(x, y)``, 0-based.
    group : str
        Name of the landmark group (menpo's default for a single group is ``"LJSON"``).
    """
    arr = _finite_points(path, points)
    doc = {
        "groups": {
            group: {
                "labels": [{"label": g, "mask": list(idx)} for g, idx in IBUG68.groups.items()],
                "landmarks": {
                    "connectivity": IBUG68.lines.tolist(),
                    "points": arr[:, ::-1].tolist(),
                },
            }
        },
        "version": 3,
    }
    return atomic_write_text(path, json.dumps(doc, indent=4, allow_nan=False) + "\n")


# --------------------------------------------------------------------------
# dlib imglab XML

_XML_WHAT = "dlib imglab XML (<dataset><images><image file=...><box ...><part name='00' x= y=/>)"


def _xml_int(path, atts, key, tag, line):
    value = atts.get(key)
    if value is None:
        raise _fail(path, f"<{tag}> has no {key}=; expected {_XML_WHAT}", line)
    value = value.strip()
    if not re.fullmatch(r"[+-]?\d+", value, re.ASCII):
        raise _fail(path, f"<{tag} {key}={value[:20]!r}> is not a whole number", line)
    return int(value)


def read_dlib_xml(path) -> list:
    """Read a dlib imglab XML file.

    Returns
    -------
    list of LandmarkEntry
        One per ``<box>`` that has parts, in file order, with ``image`` (the
        ``file`` attribute), ``box`` ``(left, top, right, bottom)`` inclusive,
        and ``image_size`` when the image has width and height.  Boxes
        without parts (plain detection boxes) carry no landmarks and are
        skipped.

    Raises
    ------
    LandmarkFileError
        Names the file and the line of the bad element.
    """
    data = _read_bytes(path)
    if not data.strip():
        raise _fail(path, f"empty file; expected {_XML_WHAT}")
    entries = []
    stack: list[str] = []
    state: dict = {}  # the open <image>, <box> and its parts
    parser = expat.ParserCreate()

    def line():
        return parser.CurrentLineNumber

    def no_doctype(*_):
        # dlib never writes one; refusing DTDs rules out entity-expansion bombs.
        raise _fail(path, "a DOCTYPE is not allowed; expected " + _XML_WHAT, line())

    def start(tag, atts):
        parent = stack[-1] if stack else None
        if parent is None and tag != "dataset":
            raise _fail(path, f"root element <{tag[:40]}>; expected <dataset>", line())
        if tag == "image" and parent == "images":
            if "file" not in atts:
                raise _fail(path, "<image> has no file=; expected " + _XML_WHAT, line())
            size = None
            if "width" in atts and "height" in atts:
                size = (_xml_int(path, atts, "width", tag, line()), _xml_int(path, atts, "height", tag, line()))
                if size[0] <= 0 or size[1] <= 0:
                    size = None  # dlib writes 0 x 0 for unknown sizes
            state["image"] = (atts["file"], size)
        elif tag == "box" and parent == "image":
            left, top = _xml_int(path, atts, "left", tag, line()), _xml_int(path, atts, "top", tag, line())
            width, height = _xml_int(path, atts, "width", tag, line()), _xml_int(path, atts, "height", tag, line())
            state["box"] = (left, top, left + width - 1, top + height - 1)
            state["box_line"] = line()
            state["parts"] = {}
        elif tag == "part" and parent == "box":
            name = atts.get("name", "")
            if not re.fullmatch(r"\d+", name, re.ASCII) or int(name) >= N_POINTS:
                raise _fail(path, f"<part name={name[:20]!r}>; expected names 00 to {N_POINTS - 1}", line())
            if int(name) in state["parts"]:
                raise _fail(path, f"part {name} appears twice in one box; expected each once", line())
            xy = []
            for key in ("x", "y"):
                if key not in atts:
                    raise _fail(path, f"<part name='{name}'> has no {key}=", line())
                xy.append(_number(atts[key].strip(), path, line(), f"a number in {key}="))
            state["parts"][int(name)] = (xy, line())
        stack.append(tag)

    def end(tag):
        stack.pop()
        if tag == "box" and stack and stack[-1] == "image" and state["parts"]:
            parts = state["parts"]
            if len(parts) != N_POINTS:
                raise _fail(path, f"the box has {len(parts)} parts; expected {N_POINTS} (00 to 67)", state["box_line"])
            order = sorted(parts)
            points = np.array([parts[i][0] for i in order])
            file, size = state["image"]
            points = validate_points(points, path, size, line=[parts[i][1] for i in order])
            entries.append(LandmarkEntry(points, image=file, box=state["box"], image_size=size))

    parser.StartDoctypeDeclHandler = no_doctype
    parser.StartElementHandler = start
    parser.EndElementHandler = end
    try:
        parser.Parse(data, True)
    except expat.ExpatError as e:
        raise _fail(path, f"invalid XML ({expat.errors.messages[e.code]}); expected {_XML_WHAT}", e.lineno) from None
    except (ValueError, LookupError) as e:
        # e.g. an unknown encoding in the XML declaration
        raise _fail(path, f"invalid XML ({str(e)[:80]}); expected {_XML_WHAT}", line()) from None
    return entries


def _int_box(path, k, e) -> tuple:
    if e.box is not None:
        try:
            box = np.asarray(e.box, dtype=np.float64)
        except (ValueError, TypeError):
            box = None
        if box is None or box.shape != (4,) or not np.isfinite(box).all():
            raise _fail(path, f"cannot write: entry {k} has box {e.box!r}; expected (left, top, right, bottom)")
        return tuple(int(v) for v in np.rint(box))
    lo = np.floor(e.points.min(axis=0)).astype(int)
    hi = np.ceil(e.points.max(axis=0)).astype(int)
    return (lo[0], lo[1], hi[0], hi[1])


def write_dlib_xml(path, entries, name="aamcore landmarks") -> Path:
    """Write entries as dlib imglab XML, one ``<image>`` per file name.

    Points are rounded to whole pixels because dlib reads nothing else.
    An entry without a box gets the bounding box of its points.

    Raises
    ------
    LandmarkFileError
        An entry has no ``image`` or bad points; nothing is written.
    """
    entries = _check_entries(path, entries)
    by_image: dict[str, list] = {}
    for k, e in enumerate(entries):
        if not e.image:
            raise _fail(path, f"cannot write: entry {k} has no image file name; dlib XML needs one")
        by_image.setdefault(e.image, []).append((k, e))
    out = [
        "<?xml version='1.0' encoding='UTF-8'?>",
        "<dataset>",
        f"<name>{_xml_text(name)}</name>",
        "<images>",
    ]
    for image, items in by_image.items():
        size = next((e.image_size for _, e in items if e.image_size), None)
        dims = f" width='{int(size[0])}' height='{int(size[1])}'" if size else ""
        out.append(f"  <image file={quoteattr(image)}{dims}>")
        for k, e in items:
            left, top, right, bottom = _int_box(path, k, e)
            out.append(f"    <box top='{top}' left='{left}' width='{right - left + 1}' height='{bottom - top + 1}'>")
            xy = np.rint(e.points).astype(int)
            out += [f"      <part name='{i:02d}' x='{x}' y='{y}'/>" for i, (x, y) in enumerate(xy)]
            out.append("    </box>")
        out.append("  </image>")
    out += ["</images>", "</dataset>", ""]
    return atomic_write_text(path, "\n".join(out))


def _xml_text(s: str) -> str:
    return s.replace("&", "&amp;").replace("<", "&lt;").replace(">", "&gt;")


# --------------------------------------------------------------------------
# landmark-track JSON

_TRACK_WHAT = "a landmark-track JSON object (clip, fps, width, height, n_frames, points n_frames x 68 x [x, y])"


def read_track_json(path) -> LandmarkTrack:
    """Read a landmark-track JSON file (``shared/data/README.md``).

    A frame whose ``points`` (or box) is ``null`` is a missing frame: NaN.
    Points are checked against ``width`` x ``height`` when both are given.

    Returns
    -------
    LandmarkTrack

    Raises
    ------
    LandmarkFileError
    """
    doc = _load_json(path, _read_bytes(path), _TRACK_WHAT)
    if not isinstance(doc, dict):
        raise _fail(path, f"the top level is not an object; expected {_TRACK_WHAT}")
    clip = doc.get("clip")
    if not isinstance(clip, str) or not clip:
        raise _fail(path, f"'clip' is missing or not a name; expected {_TRACK_WHAT}")
    fps = _opt_number(path, doc, "fps", positive=True)
    width = _opt_number(path, doc, "width", positive=True, integer=True)
    height = _opt_number(path, doc, "height", positive=True, integer=True)
    sha = doc.get("sha256")
    if sha is not None and not (isinstance(sha, str) and re.fullmatch(r"[0-9a-fA-F]{64}", sha)):
        raise _fail(path, "'sha256' is not 64 hex digits")
    frames = doc.get("points")
    if not isinstance(frames, list) or not frames:
        raise _fail(path, f"'points' is missing or empty; expected {_TRACK_WHAT}")
    n = _opt_number(path, doc, "n_frames", integer=True)
    if n is not None and n != len(frames):
        raise _fail(path, f"'points' holds {len(frames)} frames; expected n_frames = {n}")
    nan_frame = [[np.nan, np.nan]] * N_POINTS
    points = _numbers([nan_frame if f is None else f for f in frames], path, "'points'", "n_frames x 68 x [x, y]")
    if points.shape != (len(frames), N_POINTS, 2):
        raise _fail(path, f"'points' has shape {points.shape}; expected ({len(frames)}, 68, 2)")
    size = (width, height) if width and height else None
    points = validate_points(points, path, size)
    boxes = doc.get("boxes")
    if boxes is not None:
        if not isinstance(boxes, list):
            raise _fail(path, "'boxes' is not a list; expected one [left, top, right, bottom] per frame")
        boxes = _numbers([[np.nan] * 4 if b is None else b for b in boxes], path, "'boxes'",
                         "[left, top, right, bottom] per frame")
        if boxes.shape != (len(frames), 4):
            raise _fail(path, f"'boxes' has shape {boxes.shape}; expected ({len(frames)}, 4)")
    return LandmarkTrack(clip=clip, points=points, fps=fps, width=width, height=height, boxes=boxes, sha256=sha)


def _opt_number(path, doc, key, positive=False, integer=False):
    v = doc.get(key)
    if v is None:
        return None
    ok = isinstance(v, int) if integer else isinstance(v, (int, float))
    # an integer too large for a float (JSON allows any length) is no size
    ok = ok and not isinstance(v, bool) and abs(v) < 1e15
    if not ok or (positive and not v > 0):
        kind = "a whole number" if integer else "a number"
        raise _fail(path, f"'{key}' is {str(v)[:20]!r}; expected {kind}{' > 0' if positive else ''}")
    return int(v) if integer else float(v)


def write_track_json(path, track: LandmarkTrack) -> Path:
    """Write a :class:`LandmarkTrack` in the landmark-track JSON format (missing frames as ``null``)."""
    pts = np.asarray(track.points, dtype=np.float64)
    if pts.ndim != 3 or pts.shape[1:] != (N_POINTS, 2):
        raise _fail(path, f"cannot write: track points have shape {pts.shape}; expected (N, 68, 2)")
    missing = np.asarray(~np.isfinite(pts).any(axis=(1, 2)))
    if not np.isfinite(pts[~missing]).all():
        raise _fail(path, "cannot write: a frame is partly NaN; expected whole frames or none")
    doc = {
        "clip": track.clip,
        "sha256": track.sha256,
        "fps": track.fps,
        "width": track.width,
        "height": track.height,
        "n_frames": len(pts),
        "convention": "iBUG 68-point markup; (x, y) in pixels, 0-based, centre of the top-left pixel at (0, 0)",
        "points": [None if m else p.tolist() for m, p in zip(missing, pts, strict=True)],
    }
    if track.boxes is not None:
        b = np.asarray(track.boxes, dtype=np.float64)
        doc["boxes"] = [None if not np.isfinite(r).all() else [float(v) for v in r] for r in b]
    return atomic_write_text(path, json.dumps(doc, allow_nan=False) + "\n")


# --------------------------------------------------------------------------
# CSV

CSV_HEADER = ["clip", "frame", "kind"] + [f"{c}{i}" for i in range(N_POINTS) for c in "xy"]
_CSV_WHAT = "CSV with header 'clip,frame,kind,x0,y0,...,x67,y67'"


def write_csv(path, entries) -> Path:
    """Write one row per entry: ``clip, frame, kind, x0, y0, ..., x67, y67``.

    ``clip`` and ``frame`` are empty for entries that have none.
    """
    entries = _check_entries(path, entries)
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(CSV_HEADER)
    for e in entries:
        frame = "" if e.frame is None else int(e.frame)
        w.writerow([e.clip or "", frame, e.kind] + [_fmt(v) for v in e.points.ravel()])
    return atomic_write_text(path, buf.getvalue())


def read_csv(path, image_size=None) -> list:
    """Read a CSV written by :func:`write_csv`.

    Returns
    -------
    list of LandmarkEntry
        With ``clip``, ``frame`` and ``kind`` (``None`` for empty cells).

    Raises
    ------
    LandmarkFileError
        Names the file and line.
    """
    text = _decode(path, _read_bytes(path), _CSV_WHAT)
    reader = csv.reader(io.StringIO(text, newline=""))
    entries = []
    try:
        header = next(reader)
        if [h.strip() for h in header] != CSV_HEADER:
            raise _fail(path, f"header {','.join(header)[:60]!r}...; expected {_CSV_WHAT}", reader.line_num)
        for row in reader:
            ln = reader.line_num
            if not any(c.strip() for c in row):
                continue
            if len(row) != len(CSV_HEADER):
                raise _fail(path, f"{len(row)} fields; expected {len(CSV_HEADER)} (clip, frame, kind, 68 x, y)", ln)
            clip, frame, kind = (c.strip() for c in row[:3])
            if frame and not (frame.isascii() and frame.isdigit()):
                raise _fail(path, f"frame {frame[:20]!r}; expected a 0-based frame index", ln)
            if kind not in KINDS:
                raise _fail(path, f"kind {kind[:20]!r}; expected one of {', '.join(KINDS)}", ln)
            xy = [_number(c.strip(), path, ln, "a coordinate") for c in row[3:]]
            points = validate_points(np.reshape(xy, (N_POINTS, 2)), path, image_size, line=ln)
            entries.append(LandmarkEntry(points, clip=clip or None, frame=int(frame) if frame else None, kind=kind))
    except csv.Error as e:
        raise _fail(path, f"invalid CSV ({e}); expected {_CSV_WHAT}", reader.line_num) from None
    return entries


# --------------------------------------------------------------------------
# COCO keypoints


def _coco_category() -> dict:
    return {
        "id": 1,
        "name": "face",
        "supercategory": "face",
        "keypoints": list(IBUG68.point_names),
        "skeleton": (IBUG68.lines + 1).tolist(),  # COCO's skeleton is 1-based
    }


def write_coco(path, entries) -> Path:
    """Write entries as a COCO keypoints JSON file.

    One ``images`` item per distinct image (``file_name`` = the entry's
    ``image``, or ``"clip:frame"`` for video frames, with extra ``clip`` and
    ``frame`` fields); one annotation per entry, ``keypoints`` =
    ``[x, y, 2] * 68``, an extra ``kind`` field, and ``bbox``
    ``[left, top, width, height]`` from the entry's box (or its points).
    """
    entries = _check_entries(path, entries)
    images: list[dict] = []
    annotations: list[dict] = []
    ids: dict[str, int] = {}
    for k, e in enumerate(entries):
        if e.image:
            key = e.image
        elif e.clip is not None and e.frame is not None:
            key = f"{e.clip}:{int(e.frame)}"
        else:
            key = f"entry:{k}"
        if key not in ids:
            ids[key] = len(ids) + 1
            img = {"id": ids[key], "file_name": key}
            if e.image_size:
                img["width"], img["height"] = int(e.image_size[0]), int(e.image_size[1])
            if e.clip is not None:
                img["clip"] = e.clip
            if e.frame is not None:
                img["frame"] = int(e.frame)
            images.append(img)
        if e.box is not None:
            left, top, right, bottom = (float(v) for v in np.asarray(e.box, dtype=np.float64))
        else:
            (left, top), (right, bottom) = e.points.min(axis=0), e.points.max(axis=0)
        kp = np.column_stack([e.points, np.full(N_POINTS, 2.0)])
        annotations.append(
            {
                "id": k + 1,
                "image_id": ids[key],
                "category_id": 1,
                "keypoints": [float(v) if j % 3 < 2 else 2 for j, v in enumerate(kp.ravel())],
                "num_keypoints": N_POINTS,
                "bbox": [float(left), float(top), float(right - left + 1), float(bottom - top + 1)],
                "area": float((right - left + 1) * (bottom - top + 1)),
                "iscrowd": 0,
                "kind": e.kind,
            }
        )
    doc = {"images": images, "annotations": annotations, "categories": [_coco_category()]}
    return atomic_write_text(path, json.dumps(doc, allow_nan=False) + "\n")


_COCO_WHAT = "COCO keypoints JSON (images, annotations with 68 x [x, y, v] keypoints)"


def read_coco(path, image_size=None) -> list:
    """Read a COCO keypoints JSON file of 68-point faces.

    Returns
    -------
    list of LandmarkEntry
        One per annotation, with ``image`` (``file_name``), ``box``, and
        ``clip`` / ``frame`` / ``kind`` where the file has them.  A keypoint
        with ``v = 0`` (not labelled) is an error: entries need all 68.
    """
    doc = _load_json(path, _read_bytes(path), _COCO_WHAT)
    if not isinstance(doc, dict) or not isinstance(doc.get("annotations"), list):
        raise _fail(path, f"no 'annotations' list; expected {_COCO_WHAT}")
    images = doc.get("images", [])
    if not isinstance(images, list) or not all(isinstance(i, dict) and "id" in i for i in images):
        raise _fail(path, f"'images' is not a list of objects with an id; expected {_COCO_WHAT}")
    by_id = {}
    for i in images:
        try:
            by_id[i["id"]] = i
        except TypeError:  # an unhashable id
            raise _fail(path, "an image id is not a number or string") from None
    entries = []
    for k, a in enumerate(doc["annotations"]):
        where = f"annotation {k}"
        if not isinstance(a, dict):
            raise _fail(path, f"{where} is not an object; expected {_COCO_WHAT}")
        kp = _numbers(a.get("keypoints"), path, f"{where} keypoints", "68 x [x, y, v]")
        if kp.shape != (3 * N_POINTS,):
            raise _fail(path, f"{where} has {kp.size} keypoint values; expected {3 * N_POINTS} (68 x [x, y, v])")
        kp = kp.reshape(N_POINTS, 3)
        unlabelled = np.flatnonzero(kp[:, 2] == 0)
        if unlabelled.size:
            raise _fail(path, f"{where} point {unlabelled[0]} is not labelled (v = 0); expected all 68")
        try:
            img = by_id.get(a.get("image_id"), {})
        except TypeError:
            img = {}
        size = None
        w, h = img.get("width"), img.get("height")
        if isinstance(w, int) and isinstance(h, int) and w > 0 and h > 0:
            size = (w, h)
        points = validate_points(kp[:, :2], path, image_size or size)
        box = None
        if a.get("bbox") is not None:
            b = _numbers(a["bbox"], path, f"{where} bbox", "[left, top, width, height]")
            if b.shape != (4,) or not np.isfinite(b).all():
                raise _fail(path, f"{where} bbox has {b.size} values; expected [left, top, width, height]")
            box = (b[0], b[1], b[0] + b[2] - 1, b[1] + b[3] - 1)
        kind = a.get("kind", "annotation")
        if kind not in KINDS:
            raise _fail(path, f"{where} kind {str(kind)[:20]!r}; expected one of {', '.join(KINDS)}")
        clip, frame, name = img.get("clip"), img.get("frame"), img.get("file_name")
        entries.append(
            LandmarkEntry(
                points,
                image=name if isinstance(name, str) and clip is None else None,
                box=box,
                clip=clip if isinstance(clip, str) else None,
                frame=frame if isinstance(frame, int) and not isinstance(frame, bool) else None,
                kind=kind,
                image_size=size,
            )
        )
    return entries


# --------------------------------------------------------------------------
# detection and dispatch

_SUFFIX = {".pts": "pts", ".ljson": "ljson", ".xml": "dlib_xml", ".csv": "csv"}


def detect_format(path) -> str:
    """The landmark format of a file, by its content and suffix.

    Returns
    -------
    str
        One of ``"pts"``, ``"ljson"``, ``"dlib_xml"``, ``"track_json"``,
        ``"csv"``, ``"coco"``.

    Raises
    ------
    LandmarkFileError
        Unreadable, empty, or none of these formats.
    """
    data = _read_bytes(path)
    head = data[:4096].lstrip(b"\xef\xbb\xbf \t\r\n")
    suffix = Path(path).suffix.lower()
    if not head:
        raise _fail(path, "empty file; expected a landmark file (.pts, .ljson, dlib XML, track JSON, COCO or CSV)")
    if head.startswith(b"<"):
        return "dlib_xml"
    if head[:1] in (b"{", b"["):
        if suffix == ".ljson":
            return "ljson"
        doc = _load_json(path, data, "a landmark JSON file")
        if isinstance(doc, dict):
            if "annotations" in doc:
                return "coco"
            if "clip" in doc and "points" in doc:
                return "track_json"
            if "groups" in doc or "landmarks" in doc:
                return "ljson"
        raise _fail(path, "JSON of no known landmark layout; expected LJSON ('groups'), "
                          "a landmark track ('clip', 'points') or COCO ('annotations')")
    first = head.split(b"\n", 1)[0].strip().lower()
    if first.startswith((b"version:", b"n_points:")):
        return "pts"
    if first.startswith(b"clip,frame,kind"):
        return "csv"
    if suffix in _SUFFIX:
        return _SUFFIX[suffix]
    raise _fail(path, "unknown landmark format; expected .pts, .ljson, dlib XML, track JSON, COCO JSON or CSV")


def read_landmarks(path, image_size=None):
    """Read any supported landmark file.

    Returns
    -------
    LandmarkTrack
        For a landmark-track JSON (every frame of a clip).
    list of LandmarkEntry
        For every other format: one entry for ``.pts`` and ``.ljson``, one
        per face for dlib XML and COCO, one per row for CSV.

    Raises
    ------
    LandmarkFileError
    """
    fmt = detect_format(path)
    if fmt == "track_json":
        return read_track_json(path)
    if fmt == "pts":
        return [LandmarkEntry(read_pts(path, image_size))]
    if fmt == "ljson":
        return [LandmarkEntry(read_ljson(path, image_size))]
    if fmt == "dlib_xml":
        return read_dlib_xml(path)
    if fmt == "coco":
        return read_coco(path, image_size)
    return read_csv(path, image_size)
