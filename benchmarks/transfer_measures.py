"""Benchmark: the transfer measures docs/TRANSFER.md quotes (dynamics, lower-face factor, join, blur).

Setting (``_data.py``): both subjects' AAMs from the demo project's annotations; pairs made
without the correspondence step: every s1 annotated frame with the s23 annotated frame of
nearest normalised distance vector (90 pairs); mappings fitted on them with
``aamcore.mapping.base.make_regressor`` (CV folds grouped by target frame).  Source parameters
= ``AAM.project_frame`` of the source frames at their dlib reference landmarks (no
fitting); scene = s23's first training clip, frame 0 (a still).

Measured:

- ``dynamics``: lip / eye / chin Pearson r between source and result
  (``aamcore.transfer.dynamics.correlations``) on the unseen s1 clips, per method and for the mean
  predictor (``mean`` regressors: only the lower-face factor moves the result);
- ``lower_factor``: the source's unclipped factor ``f = r / r̄`` over all 8 s1 clips, and
  its correlation with the chin-to-nose-tip signal on each unseen clip;
- ``join_residual`` (px) and the blend's ``sigma_b`` (px) over the unseen clips' frames
  (sparse).

For the pipeline's own numbers (automatic pairs from SSIM, tracked landmarks) see
``demo_evaluate.py``.

Usage: python benchmarks/transfer_measures.py [--json] [--save] [--methods sparse ridge gp]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
sys.path.insert(0, str(HERE))

import _data as D  # noqa: E402
import _results  # noqa: E402
from aamcore.transfer.dynamics import correlations, signals  # noqa: E402
from aamcore.transfer.pose import lower_factor  # noqa: E402
from aamcore.transfer.synthesis import Transfer, transfer_frames  # noqa: E402

ALL_CLIPS = D.S1_TRAIN_CLIPS + D.S1_UNSEEN_CLIPS


def q(x) -> dict:
    x = np.asarray(x, float)
    return {"min": float(x.min()), "p05": float(np.quantile(x, 0.05)), "median": float(np.median(x)),
            "p95": float(np.quantile(x, 0.95)), "max": float(x.max())}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    _results.add_arguments(ap)
    ap.add_argument("--methods", nargs="+", default=["sparse", "ridge", "gp"])
    args = ap.parse_args(argv)
    D.require_demo()
    D.require_shared_data()
    run = _results.Run("transfer_measures")
    s, t = D.subject(D.SOURCE), D.subject(D.TARGET)
    scene = D.scene(0)
    params = {}
    for clip in ALL_CLIPS:
        fr, ref = D.demo_frames(D.SOURCE, clip), D.project().reference_landmarks(D.SOURCE, clip)
        params[clip] = [s.aam.project_frame(im, p) for im, p in zip(fr, ref, strict=True)]
    out = {"pairs": int(len(D.nearest_pairs()[0])),
           "scene": f"{D.TARGET} {D.project().training_clips(D.TARGET)[0]} frame 0 (still)",
           "source_points": "dlib reference landmarks of the source clip (no fitting)", "dynamics": {}}
    results = {}
    for method in [*args.methods, "mean"]:
        tr = Transfer(s.aam, t.aam, D.maps(method), s.ratio_mean, t.ratio_mean)
        out["dynamics"][method] = {}
        for clip in D.S1_UNSEEN_CLIPS:
            res = list(transfer_frames(tr, params[clip], scene))
            src_pts = D.project().reference_landmarks(D.SOURCE, clip)
            out["dynamics"][method][clip] = correlations(src_pts, np.stack([r.points for r in res]))
            if method == "sparse":
                results[clip] = (tr, res)
        print(f"[transfer_measures] {method} done", file=sys.stderr)
    f_all = np.concatenate([[lower_factor(p, s.ratio_mean, None) for p in params[c]] for c in ALL_CLIPS])
    out["lower_factor"] = {"all_8_clips": q(f_all), "corr_with_chin": {}}
    for clip in D.S1_UNSEEN_CLIPS:
        f = np.array([lower_factor(p, s.ratio_mean, None) for p in params[clip]])
        chin = signals(D.project().reference_landmarks(D.SOURCE, clip))["chin"]
        out["lower_factor"]["corr_with_chin"][clip] = float(np.corrcoef(f, chin)[0, 1])
    if results:
        jr = [r.join_residual for _, res in results.values() for r in res]
        sb = [tr.sigma(r.points) for tr, res in results.values() for r in res]
        out["join_residual_px"] = q(jr)
        out["sigma_b_px"] = q(sb)
    out["load_average_1_5_15_after"] = _results.load_average()
    run.finish(out, save=args.save, print_json=args.json)
    if not args.json:
        for m, d in out["dynamics"].items():
            print(m, d)
        print({k: out[k] for k in ("lower_factor", "join_residual_px", "sigma_b_px") if k in out})


if __name__ == "__main__":
    main()
