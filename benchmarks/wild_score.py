"""How well does a track's per-frame score separate bad frames (issue 13)?

Reads the projects that ``benchmarks/wild.py --keep DIR`` left and, per signal, reports
the ROC AUC for "NME > 0.05" over the non-annotated frames of all wild clips, and the
bad frames each threshold misses:

- ``score``: the tracker's FitResult.score (what decides ``lost``),
- ``residual``: fit_error / the model's leave-one-out residual,
- ``shape``: RMS of p / sigma,
- ``flow``: RMS distance between the fit and the optical-flow prediction from the
  previous frame's fit, in face radii (``tracking.flow_predict``),
- ``jump``: the fit's distance from the mean of its two neighbours, in face radii.

    python benchmarks/wild_score.py DIR [--clips d9,d12]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))
from _data import SHARED_DATA  # noqa: E402  (the benchmarks' one data locator)

WILD = SHARED_DATA / "wild"


def auc(x, y):
    """ROC AUC of signal x for binary labels y (Mann-Whitney)."""
    x, y = np.asarray(x, float), np.asarray(y, bool)
    if y.all() or not y.any():
        return float("nan")
    r = np.argsort(np.argsort(x)) + 1.0
    return float((r[y].sum() - y.sum() * (y.sum() + 1) / 2) / (y.sum() * (~y).sum()))


def signals(proj: Path, clip: str):
    from aamcore.fitting.measures import nme
    from aamcore.fitting.tracking import flow_predict
    from aamcore.io.video.reader import VideoReader
    from aamcore.model.aam import AAM, rms_radius

    aam = AAM.load(proj / "models" / "src.aam.npz")
    t = np.load(proj / "tracks" / "src" / f"{clip}.npz")
    ref = np.asarray(json.load(open(WILD / f"{clip}.landmarks.json"))["points"], float)
    pts = t["points"]
    e = nme(pts, ref)
    sigma = np.sqrt(aam.full.eigenvalues)
    shape = np.sqrt(np.mean((t["p"] / sigma) ** 2, 1))
    resid = t["fit_error"] / aam.levels[-1].unseen_residual
    rad = np.array([rms_radius(p) for p in pts])
    flow = np.full(len(pts), np.nan)
    with VideoReader(WILD / f"{clip}.mp4") as r:
        prev = None
        for i in range(len(pts)):
            img = np.asarray(r[i])
            if prev is not None:
                q, _ = flow_predict(prev, img, pts[i - 1])
                if q is not None:
                    flow[i] = np.sqrt(((q - pts[i]) ** 2).sum(1).mean()) / rad[i]
            prev = img
    jump = np.full(len(pts), np.nan)
    mid = (pts[:-2] + pts[2:]) / 2
    jump[1:-1] = np.sqrt(((pts[1:-1] - mid) ** 2).sum(2).mean(1)) / rad[1:-1]
    keep = ~t["annotated"].astype(bool)
    return {"nme": e[keep], "lost": t["lost"].astype(bool)[keep], "score": t["score"][keep],
            "residual": resid[keep], "shape": shape[keep], "flow": flow[keep], "jump": jump[keep],
            "clip": np.array([clip] * int(keep.sum()))}


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("dir")
    ap.add_argument("--clips", default="d0,d3,d9,d12,d18,d19,s18")
    ap.add_argument("--bad", type=float, default=0.05)
    ap.add_argument("--save", help="write the per-frame signals to this .npz")
    args = ap.parse_args(argv)
    rows = [signals(Path(args.dir) / c, c) for c in args.clips.split(",")]
    S = {k: np.concatenate([r[k] for r in rows]) for k in rows[0]}
    if args.save:
        np.savez(args.save, **S)
    bad = S["nme"] > args.bad
    print(f"frames {len(bad)}, NME > {args.bad}: {bad.sum()}, > 0.06: {(S['nme'] > 0.06).sum()}")
    for k in ("score", "residual", "shape", "flow", "jump"):
        x = np.nan_to_num(S[k], nan=0.0)
        print(f"{k:9s} AUC {auc(x, bad):.3f}  median good {np.median(x[~bad]):.3f}  bad "
              f"{np.median(x[bad]) if bad.any() else float('nan'):.3f}")


if __name__ == "__main__":
    main()
