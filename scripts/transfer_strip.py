"""The README's frame strip: source | results, a few frames of one unseen demo clip.

Reads the videos ``benchmarks/transfer_quality.py`` exported (run it first) and writes
``docs/screenshots/transfer_strip.jpg``::

    .venv/bin/python scripts/transfer_strip.py [--clip bbaf2n] [--frames 8,22,37,52,66]

Rows: the source clip, sparse with the mapped lower face (``sparse:mapped``), sparse as
shipped (the source's mouth width carried geometrically). Each row is cropped to its
person's face: the source's box from its reference landmarks, the results' from the
target's (its scene clips hold the face in about one place, as GRID does).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from aamcore.io.video.reader import VideoReader  # noqa: E402

EXPORTS = ROOT / "benchmarks" / "out" / "quality" / "exports"
PROJECT = ROOT / "benchmarks" / "out" / "quality" / "demo"
#: Tile size (width, height): five tiles are 1,150 px wide.
TILE = (230, 270)
ROWS = (("source", None), ("sparse:mapped", "sparse_mapped"), ("sparse", "sparse"))


def frames_of(path: Path, indices) -> list:
    with VideoReader(path) as r:
        return [r[i] for i in indices]


def face_box(points: np.ndarray) -> tuple:
    """(x0, y0, x1, y1): the landmarks of every frame with a margin, at the tile's aspect."""
    pts = np.asarray(points).reshape(-1, 2)
    c = 0.5 * (pts.min(0) + pts.max(0))
    half_h = 0.65 * (pts[:, 1].max() - pts[:, 1].min())
    half_w = half_h * TILE[0] / TILE[1]
    return (max(int(c[0] - half_w), 0), max(int(c[1] - half_h), 0), int(c[0] + half_w), int(c[1] + half_h))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--clip", default="bbaf2n")
    ap.add_argument("--frames", default="8,22,37,52,66")
    ap.add_argument("--out", default=str(ROOT / "docs" / "screenshots" / "transfer_strip.jpg"))
    args = ap.parse_args(argv)
    idx = [int(x) for x in args.frames.split(",")]
    from aamcore.project.project import Project

    project = Project.open(PROJECT)
    source = project.clip_path(project.source, args.clip)
    boxes = {"source": face_box(project.reference_landmarks(project.source, args.clip)),
             "target": face_box(project.reference_landmarks(project.target, project.clip_names(project.target)[0]))}
    rows = []
    for label, stem in ROWS:
        path = source if stem is None else EXPORTS / f"{args.clip}_{stem}.mp4"
        if not path.exists():
            sys.exit(f"{path}: missing; run benchmarks/transfer_quality.py first")
        x0, y0, x1, y1 = boxes["source" if stem is None else "target"]
        tiles = [cv2.resize(np.ascontiguousarray(img[y0:y1, x0:x1]), TILE, interpolation=cv2.INTER_CUBIC)
                 for img in frames_of(path, idx)]
        row = np.concatenate(tiles, axis=1)
        bar = np.full((22, row.shape[1], 3), 255, np.uint8)
        cv2.putText(bar, label, (6, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 1, cv2.LINE_AA)
        rows.append(np.concatenate([bar, row], axis=0))
    strip = np.concatenate(rows, axis=0)
    out = Path(args.out)
    # frames are RGB; OpenCV writes BGR
    ok = cv2.imwrite(str(out), cv2.cvtColor(strip, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, 88])
    if not ok:
        sys.exit(f"{out}: could not write")
    print(out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
