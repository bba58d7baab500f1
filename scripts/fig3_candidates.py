"""Render the paper's Fig. 3 for the demo: source frames and their top-5 target candidates.

For a few source frames (spread over the inner-mouth opening), one row: the
source face and its Expression Image, then the five target frames with the
highest SSIM of EIs, each with its EI and score.  Shapes are the reference
landmarks (../shared/data/landmarks); video frames are decoded with PyAV from
../shared/data/grid.

Usage: python scripts/fig3_candidates.py [--out fig3_candidates.png] [--rows 5]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import av
import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from aamcore.correspondence.expression import distance_vector, expression_image, normalised_distances, suggest_reference  # noqa: E402
from aamcore.correspondence.pairs import candidates, default_delta  # noqa: E402
from aamcore.correspondence.ssim import ssim_matrix  # noqa: E402
from aamcore.io.atomic import atomic_write_bytes  # noqa: E402

DATA = ROOT.parent / "shared" / "data"
SOURCE = ("s1", ["pripzn", "swwv9a", "lgbs8p", "bbaz5s", "swwj1a", "swiu6p"])
TARGET = ("s23", ["priazn", "lrwp9a"])
CELL = 128


def frames(speaker, clip):
    with av.open(str(DATA / "grid" / speaker / f"{clip}.mpg")) as f:
        return [fr.to_ndarray(format="rgb24") for fr in f.decode(video=0)]


def subject(speaker, clips):
    pts, ids, imgs = [], [], {}
    for c in clips:
        p = np.asarray(json.loads((DATA / "landmarks" / f"{speaker}_{c}.landmarks.json").read_text())["points"], float)
        pts.append(p)
        ids += [(c, i) for i in range(len(p))]
        imgs[c] = frames(speaker, c)
    pts = np.concatenate(pts)
    d = distance_vector(pts)
    ref = suggest_reference(pts)
    dbar = normalised_distances(d, d[ref])
    return ids, pts, dbar, expression_image(dbar), imgs, ref


def face_crop(img, pts):
    # Square box around brows, eyes and mouth (points 17-67), with a margin.
    q = pts[17:68]
    lo, hi = q.min(0), q.max(0)
    c, half = (lo + hi) / 2, (hi - lo).max() * 0.65
    x0, y0 = int(round(c[0] - half)), int(round(c[1] - half))
    s = int(round(2 * half))
    pad = np.pad(img, ((s, s), (s, s), (0, 0)), mode="edge")
    crop = pad[y0 + s:y0 + 2 * s, x0 + s:x0 + 2 * s]
    return cv2.resize(crop, (CELL, CELL), interpolation=cv2.INTER_AREA)


def cell(img, pts, ei, label, colour=(255, 255, 255)):
    face = face_crop(img, pts)
    e = cv2.resize((ei * 255).astype(np.uint8), (CELL, CELL), interpolation=cv2.INTER_NEAREST)
    out = np.concatenate([face, np.repeat(e[..., None], 3, 2)], 0).copy()
    cv2.rectangle(out, (0, 0), (CELL - 1, 2 * CELL - 1), (80, 80, 80), 1)
    cv2.putText(out, label, (3, 2 * CELL - 6), cv2.FONT_HERSHEY_SIMPLEX, 0.38, colour, 1, cv2.LINE_AA)
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="fig3_candidates.png", help="PNG to write (default: in the current folder)")
    ap.add_argument("--rows", type=int, default=5)
    args = ap.parse_args(argv)
    sid, sp, sdbar, sei, simg, sref = subject(*SOURCE)
    tid, tp, tdbar, tei, timg, tref = subject(*TARGET)
    S = ssim_matrix(sei, tei, data_range=1.0)
    delta = default_delta(S, 5)
    _, _, counts = candidates(S, delta, top_k=5)
    # Show the top 5 even where fewer pass delta (as Fig. 3 does); the
    # label's colour tells which pass (white) and which do not (grey).
    idx, sc, _ = candidates(S, -1.0, top_k=5)
    # Source rows spread over d6 (closed to wide open), skipping the reference itself.
    order = np.argsort(sdbar[:, 5])
    rows = [int(order[int(q * (len(order) - 1))]) for q in np.linspace(0.02, 0.98, args.rows)]
    lines = []
    for i in rows:
        c, k = sid[i]
        r = [cell(simg[c][k], sp[i], sei[i], f"SRC {c}:{k} d6={sdbar[i, 5]:.2f}", (255, 255, 0))]
        for col in range(5):
            j = idx[i, col]
            if j < 0:
                r.append(np.zeros((2 * CELL, CELL, 3), np.uint8))
                continue
            tc, tk = tid[j]
            r.append(cell(timg[tc][tk], tp[j], tei[j], f"{tc}:{tk} {sc[i, col]:.3f} d6={tdbar[j, 5]:.2f}",
                          (255, 255, 255) if sc[i, col] >= delta else (150, 150, 150)))
        lines.append(np.concatenate(r, 1))
        print(f"source {c}:{k} d6bar={sdbar[i, 5]:.2f} candidates={counts[i]} "
              f"top5={[(tid[j], round(float(s), 3)) for j, s in zip(idx[i], sc[i], strict=True) if j >= 0]}")
    fig = np.concatenate(lines, 0)
    ok, png = cv2.imencode(".png", cv2.cvtColor(fig, cv2.COLOR_RGB2BGR))
    atomic_write_bytes(args.out, png.tobytes())
    print(f"delta={delta:.3f} references: source {sid[sref]}, target {tid[tref]}; wrote {args.out}")


if __name__ == "__main__":
    main()
