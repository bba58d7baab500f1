"""Benchmark: does a smaller Expression Image rank candidates as the 64 px one does?

The study behind ``expression_image``'s default size (48 px, ``aamcore/expression.py``)
and the README's "rank correlation 0.985, half the cost".  Data as ``ssim_matrix.py``:
the reference landmarks of every frame of the demo's training clips, source s1 (pripzn
swwv9a lgbs8p bbaz5s swwj1a swiu6p, 450 frames), target s23 (priazn lrwp9a, 150 frames);
each subject's reference frame is :func:`aamcore.correspondence.expression.suggest_reference`'s.

For every size the SSIM matrix (``aamcore.correspondence.ssim.ssim_matrix``) is compared with the one at
64 px:

- ``spearman_all``: Spearman rank correlation over all 67,500 pairs;
- ``spearman_per_row_mean``: the same per source frame (its 150 candidates), averaged;
- ``top5_overlap``: mean fraction of a source frame's 5 best targets that are among its
  5 best at 64 px;
- ``same_best``: fraction of source frames whose best target is the same;
- ``best_ssim64_ratio``: the 64-px SSIM of the best match at this size over the 64-px
  optimum, averaged;
- ``open_mouths``: for the source frames in s1's top 10 % of d̄6 (widest inner mouth),
  the quantile of their best match's d̄6 among s23's frames: median (min);
- ``best_match_abs_dbar_diff``: mean |d̄(target) - d̄(source)| of best matches, d1..d6;
  ``best_match_d6_corr``: correlation of source and matched d̄6;
- ``seconds`` / ``cpu_seconds``: the SSIM matrix at that size (median of ``--repeats``
  interleaved rounds), and its ratio to 64 px.

Also the reason for ``suggest_reference``'s eye condition: the eye opening of s1's
widest-mouth frame against the median, and what dividing by it would do to d̄1, d̄2.

Usage: python benchmarks/ei_size.py [--json] [--save] [--sizes 32 40 48 56 64]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
from scipy.stats import spearmanr

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
sys.path.insert(0, str(HERE))

import _data as D  # noqa: E402
import _results  # noqa: E402
from aamcore.correspondence.expression import (  # noqa: E402
    distance_vector,
    expression_image,
    normalised_distances,
    suggest_reference,
)
from aamcore.correspondence.ssim import ssim_matrix  # noqa: E402

EI_CLIP = 2.5  # expression_image clips d̄ to [0, 2.5]


def subject(speaker, clips):
    pts = np.concatenate([D.landmarks(speaker, c) for c in clips])
    d = distance_vector(pts)
    ref = suggest_reference(pts)
    return d, ref, normalised_distances(d, d[ref])


def compare(S, S64, da, db) -> dict:
    n = len(S)
    rows = [spearmanr(S[i], S64[i]).statistic for i in range(n)]
    top, top64 = np.argsort(-S, axis=1)[:, :5], np.argsort(-S64, axis=1)[:, :5]
    overlap = np.mean([len(set(top[i]) & set(top64[i])) / 5 for i in range(n)])
    best, best64 = S.argmax(1), S64.argmax(1)
    ratio = S64[np.arange(n), best] / S64.max(1)
    wide = np.flatnonzero(da[:, 5] >= np.quantile(da[:, 5], 0.9))
    q = np.array([np.mean(db[:, 5] <= db[best[i], 5]) for i in wide])
    diff = np.abs(db[best] - da).mean(0)
    return {
        "spearman_all": float(spearmanr(S.ravel(), S64.ravel()).statistic),
        "spearman_per_row_mean": float(np.mean(rows)),
        "top5_overlap": float(overlap),
        "same_best": float(np.mean(best == best64)),
        "best_ssim64_ratio": float(ratio.mean()),
        "open_mouths_target_d6_quantile": {"median": float(np.median(q)), "min": float(q.min()),
                                           "source_frames": int(len(wide))},
        "best_match_abs_dbar_diff": [round(float(x), 4) for x in diff],
        "best_match_d6_corr": float(np.corrcoef(da[:, 5], db[best, 5])[0, 1]),
    }


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    _results.add_arguments(ap)
    ap.add_argument("--sizes", type=int, nargs="+", default=[32, 40, 48, 56, 64])
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args(argv)
    D.require_shared_data()
    run = _results.Run("ei_size")
    sizes = sorted(set(args.sizes) | {64})
    d1, r1, da = subject("s1", D.S1_TRAIN_CLIPS)
    d2, r2, db = subject("s23", D.S23_TRAIN_CLIPS)
    eis = {s: (expression_image(da, size=s), expression_image(db, size=s)) for s in sizes}
    times = {s: [] for s in sizes}
    cpus = {s: [] for s in sizes}
    mats = {}
    for _ in range(args.repeats):  # interleaved: every size sees the same load
        for s in sizes:
            t, c = time.perf_counter(), time.process_time()
            mats[s] = ssim_matrix(*eis[s], data_range=1.0)
            times[s].append(time.perf_counter() - t)
            cpus[s].append(time.process_time() - c)
    S64 = mats[64]
    out = {"data": "reference landmarks, every frame of the training clips: s1 450 x s23 150 frames",
           "reference_frames": {"s1": int(r1), "s23": int(r2)}, "sizes": {}}
    for s in sizes:
        row = compare(mats[s], S64, da, db)
        sec, cpu = float(np.median(times[s])), float(np.median(cpus[s]))
        row.update(seconds=sec, cpu_seconds=cpu,
                   seconds_vs_64=sec / float(np.median(times[64])),
                   cpu_vs_64=cpu / float(np.median(cpus[64])))
        out["sizes"][str(s)] = row
    # suggest_reference's eye condition: what the widest mouth alone would pick (s1)
    pts = np.concatenate([D.landmarks("s1", c) for c in D.S1_TRAIN_CLIPS])
    widest = int(np.nanargmax(d1[:, 5]))
    eye = d1[:, :2].mean(1)
    d_w = normalised_distances(d1, d1[widest])
    d_s = da
    out["reference_eye_condition_s1"] = {
        "widest_mouth_frame": widest, "suggested_frame": int(suggest_reference(pts)),
        "eye_opening_widest_mouth_frame": float(eye[widest]),
        "eye_opening_median": float(np.median(eye)),
        "eye_opening_suggested_frame": float(eye[r1]),
        "median_dbar_eyes_if_widest_mouth": float(np.median(d_w[:, :2])),
        "median_dbar_eyes_suggested": float(np.median(d_s[:, :2])),
        "fraction_dbar_eyes_clipped_at_2.5_if_widest_mouth": float(np.mean(d_w[:, :2] > EI_CLIP)),
        "fraction_dbar_eyes_clipped_at_2.5_suggested": float(np.mean(d_s[:, :2] > EI_CLIP)),
        "units": "eye opening in inter-ocular (outer eye corner) units, mean of both eyes",
    }
    out["load_average_1_5_15_after"] = _results.load_average()
    run.finish(out, save=args.save, print_json=args.json)
    if not args.json:
        for s, r in out["sizes"].items():
            print(f"{s:>3s} px: spearman {r['spearman_all']:.3f} (rows {r['spearman_per_row_mean']:.3f}) "
                  f"top5 {r['top5_overlap']:.2f} best {r['same_best']:.2f} ratio {r['best_ssim64_ratio']:.4f} "
                  f"open {r['open_mouths_target_d6_quantile']} {r['seconds']:.2f} s ({r['seconds_vs_64']:.2f} of 64)")
        print(out["reference_eye_condition_s1"])


if __name__ == "__main__":
    main()
