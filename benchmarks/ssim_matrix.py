"""Benchmark: aamcore's SSIM matrix against scikit-image's loop and a plain batched scipy baseline.

Data: the demo's training clips with their dlib reference landmarks (``_data.py``):
source s1, all 75 frames of pripzn swwv9a lgbs8p bbaz5s swwj1a swiu6p (450 Expression
Images), target s23, all frames of priazn and lrwp9a (150 EIs): 67,500 pairs.  Each
subject's reference frame is :func:`aamcore.correspondence.expression.suggest_reference`'s choice.  EIs at
each ``--sizes`` (default: 48 px, ``expression_image``'s default).

Three ways to the same matrix, timed side by side in one run, ``--repeats`` rounds,
interleaved so that all three see the same machine load; medians are reported:

- ``ours``: :func:`aamcore.correspondence.ssim.ssim_matrix` on the whole matrix (``--threads`` worker
  threads, each value timed).
- ``skimage``: ``skimage.metrics.structural_similarity(x, y, gaussian_weights=True,
  sigma=1.5, use_sample_covariance=False, data_range=1.0)`` in a Python loop over
  ``--sample`` random pairs; per-pair median extrapolated to all pairs.
- ``batched``: a plain batched numpy/scipy SSIM (``batched_ssim`` below): per-image
  means and E[x^2] filtered once per image; for every pair the product x*y filtered
  with ``scipy.ndimage.gaussian_filter`` over a stack of pairs (chunks of ``--chunk``
  pairs), same window (sigma 1.5, truncate 3.5 = skimage's 11 taps), population
  covariance, data_range 1, the SSIM map averaged over the image minus the window's
  radius (skimage's crop).  Timed on ``--baseline-pairs`` random pairs per round and
  extrapolated per pair; with ``--full-baseline`` (default) also once on the whole
  matrix at the first size, which checks the extrapolation.

Speed-ups are ``skimage_s / ours_s`` and ``batched_s / ours_s`` (both extrapolated to
the whole matrix, medians over rounds); max abs differences are against skimage on the
sampled pairs.  CPU seconds (process time) are given too, since the machine is shared.

Usage: python benchmarks/ssim_matrix.py [--json] [--save] [--sizes 32 48 64] [--threads 1 2]
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np
from scipy import ndimage as ndi
from skimage.metrics import structural_similarity

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
sys.path.insert(0, str(HERE))

import _data as D  # noqa: E402
import _results  # noqa: E402
from aamcore.correspondence.expression import distance_vector, expression_image, normalised_distances, suggest_reference  # noqa: E402
from aamcore.correspondence.ssim import ssim_matrix  # noqa: E402

SIGMA, TRUNCATE, K1, K2, DATA_RANGE = 1.5, 3.5, 0.01, 0.03, 1.0


def distances(speaker, clips):
    """Normalised distance vectors of every frame of the clips (reference landmarks)."""
    pts = np.concatenate([D.landmarks(speaker, c) for c in clips])
    d = distance_vector(pts)
    return normalised_distances(d, d[suggest_reference(pts)])


def skimage_pairs(a, b, pi, pj) -> np.ndarray:
    return np.array([structural_similarity(a[i], b[j], gaussian_weights=True, sigma=SIGMA,
                                           use_sample_covariance=False, data_range=DATA_RANGE)
                     for i, j in zip(pi, pj, strict=True)])


def batched_ssim(a, b, pi, pj, chunk: int = 512) -> np.ndarray:
    """Mean SSIM of the pairs ``(a[pi[k]], b[pj[k]])``: plain numpy + scipy.ndimage, batched.

    What a competent first vectorisation looks like: scipy's Gaussian filter (skimage's own)
    over a stack of images, the per-image moments computed once, the cross moment per pair.
    """
    r = int(TRUNCATE * SIGMA + 0.5)  # skimage's crop (window radius)
    filt = dict(sigma=(0, SIGMA, SIGMA), truncate=TRUNCATE, mode="reflect")
    c1, c2 = (K1 * DATA_RANGE) ** 2, (K2 * DATA_RANGE) ** 2

    def moments(x):
        mu = ndi.gaussian_filter(x, **filt)
        return mu, ndi.gaussian_filter(x * x, **filt) - mu * mu

    mu_a, var_a = moments(a)
    mu_b, var_b = moments(b)
    out = np.empty(len(pi))
    for s in range(0, len(pi), chunk):
        i, j = pi[s:s + chunk], pj[s:s + chunk]
        ma, mb = mu_a[i], mu_b[j]
        cov = ndi.gaussian_filter(a[i] * b[j], **filt) - ma * mb
        smap = ((2 * ma * mb + c1) * (2 * cov + c2)) / ((ma * ma + mb * mb + c1) * (var_a[i] + var_b[j] + c2))
        out[s:s + chunk] = smap[:, r:-r, r:-r].mean(axis=(1, 2))
    return out


def timed(fn):
    t, c = time.perf_counter(), time.process_time()
    x = fn()
    return x, time.perf_counter() - t, time.process_time() - c


def quantiles(x) -> dict:
    return {f"q{int(p * 100):02d}": float(np.quantile(x, p)) for p in (0.0, 0.05, 0.25, 0.5, 0.75, 0.95, 1.0)}


def bench_size(da, db, size, args, rng, full_baseline: bool) -> dict:
    a, b = expression_image(da, size=size), expression_image(db, size=size)
    n, m = len(a), len(b)
    pairs = n * m
    pi, pj = rng.integers(n, size=args.sample), rng.integers(m, size=args.sample)
    bi, bj = rng.integers(n, size=args.baseline_pairs), rng.integers(m, size=args.baseline_pairs)
    rows = {f"ours_{t}thread": [] for t in args.threads}
    rows.update(skimage=[], batched=[])
    cpu = {k: [] for k in rows}
    S, ref, base_sample = None, None, None
    load = [_results.load_average()]
    for _ in range(args.repeats):
        for t in args.threads:
            S, w, c = timed(lambda t=t: ssim_matrix(a, b, data_range=DATA_RANGE, threads=t))
            rows[f"ours_{t}thread"].append(w)
            cpu[f"ours_{t}thread"].append(c)
        ref, w, c = timed(lambda: skimage_pairs(a, b, pi, pj))
        rows["skimage"].append(w / args.sample * pairs)
        cpu["skimage"].append(c / args.sample * pairs)
        _, w, c = timed(lambda: batched_ssim(a, b, bi, bj, args.chunk))
        rows["batched"].append(w / args.baseline_pairs * pairs)
        cpu["batched"].append(c / args.baseline_pairs * pairs)
    base_sample = batched_ssim(a, b, pi, pj, args.chunk)
    load.append(_results.load_average())
    med = {k: float(np.median(v)) for k, v in rows.items()}
    med_cpu = {k: float(np.median(v)) for k, v in cpu.items()}
    ours_key = f"ours_{args.threads[0]}thread"
    out = {
        "image_size": size, "pairs": pairs, "source_frames": n, "target_frames": m,
        "seconds": med, "cpu_seconds": med_cpu,
        "seconds_runs": {k: [round(x, 4) for x in v] for k, v in rows.items()},
        "speedup_vs_skimage": med["skimage"] / med[ours_key],
        "speedup_vs_batched": med["batched"] / med[ours_key],
        "batched_vs_skimage": med["skimage"] / med["batched"],
        "speedup_vs_skimage_cpu": med_cpu["skimage"] / med_cpu[ours_key],
        "speedup_vs_batched_cpu": med_cpu["batched"] / med_cpu[ours_key],
        "speedup_basis": f"{ours_key}; medians over {args.repeats} interleaved rounds",
        "max_abs_diff_vs_skimage": {"ours": float(np.abs(S[pi, pj] - ref).max()),
                                    "batched": float(np.abs(base_sample - ref).max()),
                                    "pairs_compared": int(args.sample)},
        "load_average_1_5_15": {"before": load[0], "after": load[1]},
        "ssim_all": quantiles(S.ravel()),
        "ssim_best": quantiles(np.sort(S, axis=1)[:, -1]),
        "ssim_5th_best": quantiles(np.sort(S, axis=1)[:, -5]),
    }
    if full_baseline:
        ii, jj = np.divmod(np.arange(pairs), m)
        full, w, c = timed(lambda: batched_ssim(a, b, ii, jj, args.chunk))
        out["batched_full_matrix"] = {"seconds": w, "cpu_seconds": c,
                                      "max_abs_diff_vs_ours": float(np.abs(full.reshape(n, m) - S).max()),
                                      "load_average_1_5_15_after": _results.load_average()}
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    _results.add_arguments(ap)
    ap.add_argument("--sizes", type=int, nargs="+", default=[48], help="EI sizes in pixels")
    ap.add_argument("--threads", type=int, nargs="+", default=[1],
                    help="ssim_matrix worker threads to time (the first is the headline)")
    ap.add_argument("--sample", type=int, default=400, help="pairs timed with skimage per round")
    ap.add_argument("--baseline-pairs", type=int, default=6750, help="pairs timed with the batched baseline per round")
    ap.add_argument("--chunk", type=int, default=512, help="pairs per batched gaussian_filter call")
    ap.add_argument("--repeats", type=int, default=3, help="interleaved rounds")
    ap.add_argument("--no-full-baseline", dest="full_baseline", action="store_false",
                    help="skip the batched baseline on the whole matrix")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    D.require_shared_data()
    run = _results.Run("ssim_matrix")
    da, db = distances("s1", D.S1_TRAIN_CLIPS), distances("s23", D.S23_TRAIN_CLIPS)
    rng = np.random.default_rng(args.seed)
    res = {"data": "reference landmarks of every frame of the training clips: s1 pripzn swwv9a lgbs8p "
                   "bbaz5s swwj1a swiu6p (450), s23 priazn lrwp9a (150)",
           "settings": {"sigma": SIGMA, "truncate": TRUNCATE, "K1": K1, "K2": K2, "data_range": DATA_RANGE,
                        "covariance": "population", "sample": args.sample,
                        "baseline_pairs": args.baseline_pairs, "chunk": args.chunk, "repeats": args.repeats,
                        "threads": args.threads, "blas_threads_env": os.environ.get("OPENBLAS_NUM_THREADS")},
           "sizes": {}}
    for k, size in enumerate(args.sizes):
        res["sizes"][str(size)] = bench_size(da, db, size, args, rng, args.full_baseline and k == 0)
        print(f"[ssim_matrix] {size} px done", file=sys.stderr)
    head = res["sizes"][str(args.sizes[0])]
    res["headline"] = {"image_size": args.sizes[0], "ours_s": head["seconds"][f"ours_{args.threads[0]}thread"],
                       "speedup_vs_skimage": head["speedup_vs_skimage"],
                       "speedup_vs_batched": head["speedup_vs_batched"],
                       "max_abs_diff_ours": head["max_abs_diff_vs_skimage"]["ours"],
                       "max_abs_diff_batched": head["max_abs_diff_vs_skimage"]["batched"]}
    run.finish(res, save=args.save, print_json=args.json)
    if not args.json:
        for size, r in res["sizes"].items():
            print(f"{size} px: " + ", ".join(f"{k} {v:.2f} s" for k, v in r["seconds"].items())
                  + f"; x{r['speedup_vs_skimage']:.1f} vs skimage, x{r['speedup_vs_batched']:.1f} vs batched; "
                  f"max diff {r['max_abs_diff_vs_skimage']}")


if __name__ == "__main__":
    main()
