"""Benchmark: automatic pairs that agree on the mouth width (issue 17), measured at each step.

Run with the project's venv (after ``transfer_quality.py`` has built its projects)::

    .venv/bin/python benchmarks/pair_agreement.py --save
    .venv/bin/python benchmarks/pair_agreement.py --variants none,width --no-wild

For each agreement variant (weights of ``aamcore.correspondence.pairs.auto_pairs`` over
``expression.agreement_features``: eye opening, lip opening, mouth width, chin to nose,
mouth width in the lower-face frame), on a copy of ``benchmarks/out/quality/demo`` (s1 ->
s23) and ``.../wild`` (d3 -> d18):

1. ``aamcore accept --auto`` with those weights (``auto_accept(agreement=...)``), and the
   pairs' agreement: Pearson r of source vs target frame over the accepted pairs (lip,
   width, chin, eye; similarity-normalised shapes);
2. sparse retrained on them; the transferred *shapes*' r against the source's reference
   landmarks on each unseen clip (``steps.transfer.dynamics``), and the ratio of their
   width's standard deviation to the source's;
3. the export measured from outside (``transfer_quality.measure_clip``: dlib), for sparse
   and ``sparse:geometric``;
4. leave-one-out RMSE of sparse on the variant's own pairs (``evaluate_mappings``; the
   pairs differ between variants, so this is each variant's own fit, not one yardstick).
"""

from __future__ import annotations

import argparse
import shutil
import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
sys.path.insert(0, str(HERE))

import _results  # noqa: E402
import transfer_quality as tq  # noqa: E402

#: Variants: name -> weights over agreement_features (eye, lip, width, chin, lower-frame width).
VARIANTS = {
    "none": (0.0, 0.0, 0.0, 0.0, 0.0),       # SSIM alone (the default)
    "width": (0.05, 0.0, 0.0, 0.0, 0.1),     # pairs.WIDTH_AGREEMENT
    "width_eye_units": (0.0, 0.0, 0.1, 0.0, 0.0),
    "width_chin": (0.05, 0.0, 0.1, 0.1, 0.0),
}


def run_variant(name, weights, which):
    from aamcore.project.project import Project
    from aamcore.project.store import load_pairs
    from aamcore.steps import correspondence as sc
    from aamcore.steps import mappings as sm
    from aamcore.steps import transfer as st
    from aamcore.transfer.dynamics import signals

    dst = tq.OUT / "agreement" / f"{which}_{name}"
    if dst.exists():
        shutil.rmtree(dst)
    shutil.copytree(tq.OUT / which, dst, symlinks=True, ignore=shutil.ignore_patterns("exports"))
    proj = Project.open(dst)
    sc.auto_accept(proj, proj.settings.get("auto_pairs", 100), agreement=weights)
    src, tgt = sc.expression_data(proj, proj.source), sc.expression_data(proj, proj.target)
    accepted = list(load_pairs(proj))
    i = [src.row(p.source) for p in accepted]
    j = [tgt.row(p.target) for p in accepted]
    a, b = signals(src.points[i], extra=True), signals(tgt.points[j], extra=True)
    row = {"pairs": {k: float(np.corrcoef(a[k], b[k])[0, 1]) for k in ("lip", "width", "chin", "eye")},
           "target_frames_used": len(set(j))}
    sm.train(proj, ["sparse"])
    row["loo_sparse"] = sm.evaluate_mappings(proj, ["sparse"]).get("sparse")
    # The demo's unseen clips; the wild pair's source clip, as transfer_quality.py measures it.
    clips = proj.unseen_clips(proj.source) or ["d3"]
    for clip in clips:
        try:
            dyn = st.dynamics(proj, clip, "sparse")
        except Exception:  # a scene with lost frames (wild): onto its first frame
            dyn = st.dynamics(proj, clip, "sparse", onto=f"{proj.training_clips(proj.target)[0]}:0")
        s0 = signals(proj.reference_landmarks(proj.source, clip), extra=True)
        s1 = signals(dyn["result_points"], extra=True)
        shapes = {k: tq.pearson(s1[k], s0[k]) for k in ("lip", "width", "chin")}
        shapes["width_std_ratio"] = float(np.nanstd(s1["width"]) / np.nanstd(s0["width"]))
        out = tq.OUT / "agreement" / "exports"
        out.mkdir(parents=True, exist_ok=True)
        m = tq.measure_clip(proj, clip, ["sparse", "sparse:geometric"], out, colour=False)
        keep = ("lip", "eye", "width", "chin", "brow", "blink_depth", "sharpness_ratio", "lag")
        row[clip] = {"shapes": shapes, "source_lag": m["source"]["lag"],
                     **{meth: {k: m["methods"][meth].get(k) for k in keep} for meth in m["methods"]}}
    return row


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    _results.add_arguments(ap)
    ap.add_argument("--variants", default=",".join(VARIANTS))
    ap.add_argument("--no-wild", action="store_true")
    args = ap.parse_args(argv)
    run = _results.Run("pair_agreement", argv)
    tq.ensure_venv()
    tq.make_demo(False)
    projects = ["demo"] + ([] if args.no_wild else ["wild"])
    if not args.no_wild:
        tq.make_wild(False)
    result = {"variants": {}, "weights": {}}
    for name in args.variants.split(","):
        result["weights"][name] = VARIANTS[name]
        for which in projects:
            tq.log(f"{which} {name} ...")
            result["variants"][f"{which}:{name}"] = run_variant(name, VARIANTS[name], which)
    run.finish(result, save=args.save, print_json=args.json)
    if not args.json:
        for key, row in result["variants"].items():
            print(key, row["pairs"])
            for clip, c in row.items():
                if isinstance(c, dict) and "shapes" in c:
                    print(f"  {clip} shapes {c['shapes']}\n  {clip} sparse {c['sparse']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
