"""Which landmark format a file is, and reading a file of any of them.

Formats (one module each, beside this one; :mod:`~aamcore.io.landmarks.validation` holds
what they share: the in-memory convention, :class:`LandmarkEntry` and the checks)
-------------------------------------------------------------------------------------
``pts`` (:mod:`~aamcore.io.landmarks.pts`)
    iBUG / 300-W ``.pts``; coordinates on disk are 1-based (1 subtracted on read, added on write).
``ljson`` (:mod:`~aamcore.io.landmarks.ljson`)
    menpo LJSON, versions 1, 2 and 3; ``[y, x]`` on disk, 0-based.
``dlib_xml`` (:mod:`~aamcore.io.landmarks.dlib_xml`)
    dlib imglab XML; integer pixels, inclusive boxes.
``track_json`` (:mod:`~aamcore.io.landmarks.track_json`)
    the landmark-track JSON of ``shared/data/README.md``: one clip, every frame.
``csv`` (:mod:`~aamcore.io.landmarks.csv`)
    one row per frame: ``clip, frame, kind, x0, y0, ..., x67, y67``.
``coco`` (:mod:`~aamcore.io.landmarks.coco`)
    COCO keypoints JSON, pixel indices written unshifted.
"""

from __future__ import annotations

from pathlib import Path

from aamcore.io.landmarks.coco import read_coco
from aamcore.io.landmarks.csv import read_csv
from aamcore.io.landmarks.dlib_xml import read_dlib_xml
from aamcore.io.landmarks.ljson import read_ljson
from aamcore.io.landmarks.pts import read_pts
from aamcore.io.landmarks.track_json import read_track_json
from aamcore.io.landmarks.validation import LandmarkEntry, _fail, _load_json, _read_bytes

__all__ = ["FORMATS", "detect_format", "read_landmarks"]

#: What :func:`detect_format` can return.
FORMATS = ("pts", "ljson", "dlib_xml", "track_json", "csv", "coco")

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
