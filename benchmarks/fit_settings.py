"""Benchmark: the fitter settings docs/FITTING.md argues for, each against its alternative.

Protocol of ``fit_speed.py`` (``_data.py``): s1's model from its 90 training frames, one fit
per held-out frame (510: the other frames of the training clips and all of the unseen
bbaf2n and lrbr4n) from the reference shape under a fixed-seed random similarity (scale
+-4 %, rotation +-4 deg, translation +-5 % of the face size), NME against the dlib
reference.  All variants fit the same frames from the same starts, interleaved frame by
frame, so they see the same machine load.

Variants (``aamcore.fitting.fitter.Fitter`` options):

- ``sic``: defaults;  ``sic_no_clip``: ``clip_std=None`` (no +-3 sigma limit);
- ``fast``: defaults (8 modes projected out, ``tol`` 0.02, one final SIC iteration);
  ``fast_no_polish``: ``sic_polish=0``;  ``fast_tol_0.01``: the SIC tolerance;
  ``fast_all_modes``: every grey appearance mode projected out, then the SIC step;
  ``fast_all_modes_no_polish``: plain project-out (every mode, no SIC step).

Also the divergence tests (``track_clip`` trusts a fit while ``FitResult.score <= 1``;
before that, residual and Mahalanobis tests: good fits <= 2.4 k, diverged >= 4.5 k,
residual 3x-15x higher): fits of the same frames from far starts (scale
+-20 %, rotation +-20 deg, translation +-30 % of the face size); a fit is "good" when its
NME < 0.03 and "diverged" when > 0.08.  For each: the squared Mahalanobis distance of the
shape parameters over k (``sum((p / sigma)^2) / k``) and the residual over the median
residual of the good P1 fits, and ``FitResult.score``.

Usage: python benchmarks/fit_settings.py [--json] [--save] [--frames-step 1]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
sys.path.insert(0, str(HERE))

import _data as D  # noqa: E402
import _results  # noqa: E402
from aamcore.fitting.fitter import GOOD_SCORE, Fitter  # noqa: E402
from aamcore.fitting.measures import nme, summary  # noqa: E402
from aamcore.model.aam import build_aam  # noqa: E402
from aamcore.threads import single_threaded_blas  # noqa: E402

GOOD, DIVERGED = 0.03, 0.08


def variants(aam) -> dict:
    n_modes = max(lv.appearance.n_modes for lv in aam.levels)
    return {
        "sic": Fitter(aam, "sic"),
        "sic_no_clip": Fitter(aam, "sic", clip_std=None),
        "fast": Fitter(aam, "fast"),
        "fast_no_polish": Fitter(aam, "fast", sic_polish=0),
        "fast_tol_0.01": Fitter(aam, "fast", tol=0.01),
        "fast_all_modes": Fitter(aam, "fast", po_modes=n_modes),
        "fast_all_modes_no_polish": Fitter(aam, "fast", po_modes=n_modes, sic_polish=0),
    }


def _summ(errs, ids):
    s = summary(errs, ids)
    return {k: (round(v, 5) if isinstance(v, float) else v) for k, v in s.items()}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    _results.add_arguments(ap)
    ap.add_argument("--frames-step", type=int, default=1, help="use every N-th held-out frame")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    D.require_shared_data()
    run = _results.Run("fit_settings")
    images, shapes, _ = D.training_set("s1")
    aam = build_aam(images, shapes)
    fitters = variants(aam)
    frames = [(c, i) for c, idx in D.held_out("s1") for i in idx][::args.frames_step]
    rng = np.random.default_rng(args.seed)
    rng_far = np.random.default_rng(args.seed + 100)
    rec = {k: {"nme": [], "ms": [], "cpu_ms": [], "iters": []} for k in fitters}
    far = {"sic": [], "fast": []}
    good_p1 = {"sic": [], "fast": []}
    sigma = np.sqrt(aam.full.eigenvalues)
    k_modes = len(sigma)
    ids = []
    with single_threaded_blas():
        for clip, i in frames:
            im, lm = D.frames("s1", clip)[i], D.landmarks("s1", clip)[i]
            start = D.perturb(lm, rng)
            start_far = D.perturb(lm, rng_far, scale=0.2, angle_deg=20.0, shift=0.3)
            ids.append(f"{clip}:{i}")
            for name, f in fitters.items():
                t, c = time.perf_counter(), time.process_time()
                r = f.fit(im, start)
                rec[name]["ms"].append((time.perf_counter() - t) * 1e3)
                rec[name]["cpu_ms"].append((time.process_time() - c) * 1e3)
                rec[name]["nme"].append(float(nme(r.points, lm)))
                rec[name]["iters"].append(r.n_iters)
                if name in good_p1:
                    good_p1[name].append((float(nme(r.points, lm)), r.error,
                                          float(((r.p / sigma) ** 2).sum()) / k_modes,
                                          float(getattr(r, "score", np.nan))))
            for name in far:
                r = fitters[name].fit(im, start_far)
                far[name].append((float(nme(r.points, lm)), r.error, float(((r.p / sigma) ** 2).sum()) / k_modes,
                                   float(getattr(r, "score", np.nan))))
    out = {"frames": len(frames), "frames_step": args.frames_step, "model_modes": aam.n_modes,
           "fitting_modes": [lv.appearance.n_modes for lv in aam.levels], "variants": {}}
    for name, r in rec.items():
        out["variants"][name] = {"nme": _summ(r["nme"], ids), "ms_per_fit_median": float(np.median(r["ms"])),
                                 "cpu_ms_per_fit_median": float(np.median(r["cpu_ms"])),
                                 "cpu_ms_per_fit_mean": float(np.mean(r["cpu_ms"])),
                                 "iters_mean": float(np.mean(r["iters"]))}
    v = out["variants"]
    out["ratios"] = {
        "fast_no_polish_cpu_vs_fast": v["fast_no_polish"]["cpu_ms_per_fit_mean"] / v["fast"]["cpu_ms_per_fit_mean"],
        "fast_iters_vs_tol_0.01": v["fast"]["iters_mean"] / v["fast_tol_0.01"]["iters_mean"],
        "fast_cpu_vs_tol_0.01": v["fast"]["cpu_ms_per_fit_mean"] / v["fast_tol_0.01"]["cpu_ms_per_fit_mean"],
    }
    div = {}
    for name in far:
        allfits = np.array(good_p1[name] + far[name])
        e, res, maha, score = allfits[:, 0], allfits[:, 1], allfits[:, 2], allfits[:, 3]
        ref_res = float(np.median(np.array(good_p1[name])[:, 1]))
        g, d = e < GOOD, e > DIVERGED
        q = lambda x: ({"min": float(x.min()), "p01": float(np.quantile(x, 0.01)),  # noqa: E731
                        "median": float(np.median(x)), "p99": float(np.quantile(x, 0.99)),
                        "max": float(x.max()), "n": int(len(x))} if len(x) else None)
        div[name] = {
            "good_fits": {"mahalanobis_over_k": q(maha[g]), "residual_over_good_median": q(res[g] / ref_res),
                          "score": q(score[g]) if np.isfinite(score).all() else None},
            "diverged_fits": {"mahalanobis_over_k": q(maha[d]), "residual_over_good_median": q(res[d] / ref_res),
                              "score": q(score[d]) if np.isfinite(score).all() else None},
            # track_clip's current test: a fit is trusted while FitResult.score <= GOOD_SCORE
            f"score_test_{GOOD_SCORE:g}": (
                {"diverged_caught": float(np.mean(score[d] > GOOD_SCORE)) if d.any() else None,
                 "good_flagged": float(np.mean(score[g] > GOOD_SCORE))}
                if np.isfinite(score).all() else None),
            "shape_test_3.5k": {"diverged_caught": float(np.mean(maha[d] > 3.5)) if d.any() else None,
                                "good_flagged": float(np.mean(maha[g] > 3.5))},
            "residual_test_2.5x": {"diverged_caught": float(np.mean(res[d] > 2.5 * ref_res)) if d.any() else None,
                                   "good_flagged": float(np.mean(res[g] > 2.5 * ref_res))},
            "either_test": {"diverged_caught": float(np.mean((maha[d] > 3.5) | (res[d] > 2.5 * ref_res)))
                            if d.any() else None},
        }
    train_res = float(np.median(aam.levels[-1].residuals))
    held_res = {name: float(np.median(np.array(good_p1[name])[:, 1])) for name in good_p1}
    out["residuals"] = {"training_median": train_res, "held_out_p1_median": held_res,
                        "held_out_over_training": {k: v / train_res for k, v in held_res.items()},
                        "note": "tracking.py: fits of unseen frames leave ~2x the training (in-sample) residual"}
    out["divergence"] = {"good_nme_below": GOOD, "diverged_nme_above": DIVERGED,
                         "starts": "P1 starts (as above) and far starts (scale +-20 %, rotation +-20 deg, "
                                   "translation +-30 % of face size)",
                         "residual_reference": "median residual of the good P1 fits",
                         "by_algorithm": div}
    out["load_average_1_5_15_after"] = _results.load_average()
    run.finish(out, save=args.save, print_json=args.json)
    if not args.json:
        for name, r in out["variants"].items():
            n = r["nme"]
            print(f"{name:15s} NME {n['mean']:.4f} / {n['p95']:.4f} / {n['max']:.4f}  "
                  f"{r['cpu_ms_per_fit_mean']:.1f} ms CPU  {r['iters_mean']:.1f} iters")
        print(out["ratios"])
        for name, d in div.items():
            print(name, d)


if __name__ == "__main__":
    main()
