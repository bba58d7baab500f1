"""Landmark-track JSON files: one clip, every frame.

The format of ``shared/data/README.md``: ``clip``, ``fps``, ``width``, ``height``,
``n_frames`` and ``points`` (``n_frames x 68 x [x, y]``, 0-based; a missing frame is
``null``), optionally ``boxes`` and the video's ``sha256``.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from aamcore.io.atomic import atomic_write_text
from aamcore.io.landmarks.validation import N_POINTS, _fail, _load_json, _numbers, _read_bytes, validate_points

__all__ = ["LandmarkTrack", "read_track_json", "write_track_json"]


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
