"""CSV landmark tables: one row per frame, ``clip, frame, kind, x0, y0, ..., x67, y67``."""

from __future__ import annotations

import csv
import io
from pathlib import Path

import numpy as np

from aamcore.io.atomic import atomic_write_text
from aamcore.io.landmarks.validation import (
    KINDS,
    N_POINTS,
    LandmarkEntry,
    _check_entries,
    _decode,
    _fail,
    _fmt,
    _number,
    _read_bytes,
    validate_points,
)

__all__ = ["CSV_HEADER", "read_csv", "write_csv"]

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
