"""Benchmark: the vectorised SSIM matrix against a loop of scikit-image.

On the demo's training frames: source s1, all 75 frames of pripzn swwv9a
lgbs8p bbaz5s swwj1a swiu6p (450 EIs); target s23, all frames of priazn and
lrwp9a (150 EIs); 67,500 pairs.  Our matrix is timed whole (median of
``--repeats`` runs); skimage's ``structural_similarity`` is timed on a random
subset of pairs (``--sample``) in the same run, interleaved with ours, and
its per-pair median extrapolated to all pairs.  The subset also gives the
largest difference between the two.  EIs are drawn at
``expression_image``'s default size (48 px).  Also reported: our CPU time
(all threads) and the 1-minute load average before / after, since the
machine is shared.

Usage: python benchmarks/ssim_matrix.py [--json] [--sample 400] [--repeats 3]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np
from skimage.metrics import structural_similarity

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from aamcore.expression import distance_vector, expression_image, normalised_distances, suggest_reference  # noqa: E402
from aamcore.ssim import ssim_matrix  # noqa: E402

DATA = ROOT.parent / "shared" / "data" / "landmarks"
SOURCE = ("s1", ["pripzn", "swwv9a", "lgbs8p", "bbaz5s", "swwj1a", "swiu6p"])
TARGET = ("s23", ["priazn", "lrwp9a"])


def eis(speaker, clips):
    pts = np.concatenate([
        np.asarray(json.loads((DATA / f"{speaker}_{c}.landmarks.json").read_text())["points"], float)
        for c in clips
    ])
    d = distance_vector(pts)
    return expression_image(normalised_distances(d, d[suggest_reference(pts)]))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    ap.add_argument("--sample", type=int, default=400, help="pairs timed with skimage")
    ap.add_argument("--repeats", type=int, default=3, help="runs of the whole matrix")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)

    a, b = eis(*SOURCE), eis(*TARGET)
    n, m = len(a), len(b)
    rng = np.random.default_rng(args.seed)
    pi, pj = rng.integers(n, size=args.sample), rng.integers(m, size=args.sample)

    ours, cpu, theirs, S = [], [], [], None
    load0 = os.getloadavg()[0]
    for _ in range(args.repeats):  # interleave so both see the same machine load
        t, c = time.perf_counter(), time.process_time()
        S = ssim_matrix(a, b, data_range=1.0)
        ours.append(time.perf_counter() - t)
        cpu.append(time.process_time() - c)
        t = time.perf_counter()
        ref = np.array([
            structural_similarity(a[i], b[j], gaussian_weights=True, sigma=1.5,
                                  use_sample_covariance=False, data_range=1.0)
            for i, j in zip(pi, pj)
        ])
        theirs.append((time.perf_counter() - t) / args.sample)
    sec = float(np.median(ours))
    sk_sec = float(np.median(theirs)) * n * m
    q = lambda x: {f"q{int(p * 100):02d}": float(np.quantile(x, p)) for p in (0.0, 0.05, 0.25, 0.5, 0.75, 0.95, 1.0)}  # noqa: E731
    srt = np.sort(S, axis=1)[:, ::-1]
    out = {
        "pairs": n * m,
        "source_frames": n,
        "target_frames": m,
        "seconds": sec,
        "seconds_runs": ours,
        "cpu_seconds": float(np.median(cpu)),
        "cpu_note": "process CPU time of our matrix (all threads), median; ~ wall time on one idle core",
        "load_average_1min": [load0, os.getloadavg()[0]],
        "image_size": int(a.shape[1]),
        "skimage_seconds": sk_sec,
        "skimage_extrapolated": True,
        "skimage_note": f"skimage timed on {args.sample} random pairs per run, per-pair median x {n * m} pairs",
        "speedup": sk_sec / sec,
        "max_abs_diff": float(np.abs(S[pi, pj] - ref).max()),
        "ssim_all": q(S.ravel()),
        "ssim_best": q(srt[:, 0]),
        "ssim_5th_best": q(srt[:, 4]),
    }
    if args.json:
        print(json.dumps(out))
    else:
        for k, v in out.items():
            print(f"{k}: {v}")


if __name__ == "__main__":
    main()
