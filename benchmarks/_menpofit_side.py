"""The menpofit 0.7.1 side of ``fit_vs_menpofit.py``.

Runs ONLY in the separate venv ``benchmarks/.menpofit-venv`` (numpy < 2, scipy <
1.14; see benchmarks/README.md); ``fit_vs_menpofit.py`` creates that venv and starts
this script as a subprocess. It reads ``benchmarks/out/bench_data.npz`` (written by
``_bench_data.prepare``), builds a ``menpofit.aam.HolisticAAM`` on the 90 training
frames (grey, raw pixels, 2 scales, ~9,000 reference-frame pixels, 95 % shape and
appearance variance), fits the test frames with Lucas-Kanade AAM fitters (SIC,
Wiberg, project-out) from the P1 initial shapes and by tracking (P2), and writes one
JSON file of per-fit records (NME, milliseconds, iterations) for the caller to
summarise.

menpo points are (y, x): every shape crosses that boundary through ``_pc`` /
``_xy`` below. A menpofit fitter writes into the models it was built from (active
component counts, the transform's target), so each fitter gets its own deep copy of
the AAM.
"""

from __future__ import annotations

import argparse
import copy
import json
import os
import platform
import sys
import time
import warnings
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import numpy as np

import _bench_data as bd

warnings.filterwarnings("ignore")  # menpo/menpofit warn on Delaunay reference frames etc.

import menpo  # noqa: E402
import menpofit  # noqa: E402
from menpo.feature import no_op  # noqa: E402
from menpo.image import Image  # noqa: E402
from menpo.shape import PointCloud  # noqa: E402
from menpofit.aam import (  # noqa: E402
    HolisticAAM,
    LucasKanadeAAMFitter,
    ProjectOutInverseCompositional,
    SimultaneousInverseCompositional,
    WibergInverseCompositional,
)
from menpofit.builder import build_reference_frame, compute_reference_shape  # noqa: E402

ALGORITHMS = {
    "sic": SimultaneousInverseCompositional,
    "wiberg": WibergInverseCompositional,
    "po": ProjectOutInverseCompositional,
}


def _pc(xy: np.ndarray) -> PointCloud:
    return PointCloud(np.ascontiguousarray(np.asarray(xy, dtype=np.float64)[:, ::-1]))


def _xy(pc: PointCloud) -> np.ndarray:
    return np.asarray(pc.points, dtype=np.float64)[:, ::-1].copy()


def _grey_image(rgb: np.ndarray) -> Image:
    return Image(bd.to_grey(rgb), copy=False)


def reference_pixels(shapes, diagonal) -> int:
    """Masked pixels of the full-scale reference frame for a given ``diagonal``."""
    ref = compute_reference_shape(shapes, diagonal)
    return int(build_reference_frame(ref).n_true_pixels())


def diagonal_for_pixels(shapes, target: int) -> float:
    """The ``diagonal`` whose full-scale reference frame has about ``target`` pixels."""
    d = 150.0
    for _ in range(6):  # pixels grow as diagonal**2: a few secant-like steps suffice
        n = reference_pixels(shapes, d)
        d_new = d * float(np.sqrt(target / n))
        if abs(d_new - d) < 0.05:
            break
        d = d_new
    return float(d)


def build(data: bd.BenchData) -> tuple:
    images = []
    for i in data.train_ids:
        img = _grey_image(data.frames[i])
        img.landmarks["gt"] = _pc(data.reference[i])
        images.append(img)
    shapes = [im.landmarks["gt"] for im in images]
    diagonal = diagonal_for_pixels(shapes, data.meta["reference_pixels"])
    t0 = time.perf_counter()
    aam = HolisticAAM(
        images,
        group="gt",
        holistic_features=no_op,
        diagonal=diagonal,
        scales=tuple(data.meta["scales"]),
        max_shape_components=data.meta["shape_variance"],
        max_appearance_components=data.meta["texture_variance"],
        verbose=False,
    )
    build_s = time.perf_counter() - t0
    size = {
        "diagonal": diagonal,
        "n_points": 68,
        "scales": list(aam.scales),
        "reference_pixels": [int(am.mean().n_true_pixels()) for am in aam.appearance_models],
        "shape_modes": [int(sm.model.n_active_components) for sm in aam.shape_models],
        "global_shape_params": [int(sm.n_global_parameters) for sm in aam.shape_models],
        "appearance_modes": [int(am.n_active_components) for am in aam.appearance_models],
        "channels": 1,
        "build_s": build_s,
    }
    return aam, size


def _fit(fitter, image, init_xy, max_iters):
    c0, t0 = time.process_time(), time.perf_counter()
    res = fitter.fit_from_shape(image, _pc(init_xy), max_iters=max_iters)
    dt, dc = time.perf_counter() - t0, time.process_time() - c0
    return _xy(res.final_shape), dt, dc, int(res.n_iters), [int(v) for v in res.n_iters_per_scale]


def run_fitter(aam, name, data, protocols, max_iters, log, p1_stride=1):
    fitter = LucasKanadeAAMFitter(copy.deepcopy(aam), lk_algorithm_cls=ALGORITHMS[name])
    images = {}

    def image(i):
        if i not in images:
            images[i] = _grey_image(data.frames[i])
        return images[i]

    # Warm-up (first-call costs: caches, lazy imports), not recorded.
    i0 = data.test_ids[0]
    _fit(fitter, image(i0), data.init_p1[i0], max_iters)
    out = {}
    if "p1" in protocols:
        recs = []
        p1_ids = data.test_ids[::p1_stride]
        for k, i in enumerate(p1_ids):
            pts, dt, dc, it, li = _fit(fitter, image(i), data.init_p1[i], max_iters)
            recs.append({"row": int(i), "nme": bd.nme(pts, data.reference[i]),
                         "ms": dt * 1e3, "cpu_ms": dc * 1e3, "iters": it,
                         "level_iters": li})
            if (k + 1) % 100 == 0:
                log(f"menpofit {name} P1 {k + 1}/{len(p1_ids)}")
        out["p1"] = recs
    if "p2" in protocols:
        recs = []
        for ci in range(len(data.clips)):
            seq = data.clip_sequence(ci)
            prev = data.init_p1[seq[0]]
            for i in seq:
                pts, dt, dc, it, li = _fit(fitter, image(i), prev, max_iters)
                prev = pts
                if not data.train[i]:
                    recs.append({"row": int(i), "nme": bd.nme(pts, data.reference[i]),
                                 "ms": dt * 1e3, "cpu_ms": dc * 1e3, "iters": it,
                         "level_iters": li})
            log(f"menpofit {name} P2 clip {data.clips[ci]} done")
        out["p2"] = recs
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=bd.DATA_PATH)
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--fitters", default="sic:p1,p2;wiberg:p1,p2;po:p1",
                    help="fitter:protocols;... (fitters sic, wiberg, po; protocols p1, p2; "
                         "p1@K fits every K-th test frame only)")
    ap.add_argument("--threads", type=int, default=0,
                    help="BLAS / OpenCV threads (0: the libraries' defaults)")
    args = ap.parse_args(argv)
    if args.threads > 0:
        # The caller also sets OPENBLAS_NUM_THREADS etc. before numpy loads; this
        # covers a direct run.
        from threadpoolctl import threadpool_limits
        threadpool_limits(args.threads)  # stays in force for the whole process
        try:
            import cv2
            cv2.setNumThreads(args.threads)
        except ImportError:
            pass

    def log(msg):
        print(f"[menpofit side] {msg}", file=sys.stderr, flush=True)

    data = bd.BenchData(args.data)
    n_scales = len(data.meta["scales"])
    total = int(data.meta["max_iters"])
    max_iters = [total // n_scales] * n_scales
    log(f"building HolisticAAM on {len(data.train_ids)} frames")
    aam, size = build(data)
    log(f"built in {size['build_s']:.1f} s: {size}")
    result = {
        "versions": {
            "python": platform.python_version(),
            "menpo": menpo.__version__,
            "menpofit": menpofit.__version__,
            "numpy": np.__version__,
            "scipy": __import__("scipy").__version__,
        },
        "model": size,
        "max_iters_per_scale": max_iters,
        "threads": args.threads or "library defaults",
        "fits": {},
    }
    try:
        from threadpoolctl import threadpool_info
        result["blas"] = [{k: d.get(k) for k in ("internal_api", "version", "num_threads",
                                                 "architecture")} for d in threadpool_info()]
    except Exception:  # threadpoolctl comes with scikit-learn; only a note if missing
        result["blas"] = None
    for spec in args.fitters.split(";"):
        spec = spec.strip()
        if not spec:
            continue
        name, _, prot = spec.partition(":")
        tokens = [p for p in prot.split(",") if p] or ["p1", "p2"]
        protocols, stride = [], 1
        for tok in tokens:
            p, _, k = tok.partition("@")
            protocols.append(p)
            if p == "p1" and k:
                stride = max(int(k), 1)
        result.setdefault("p1_stride", {})[name] = stride
        t0 = time.perf_counter()
        try:
            result["fits"][name] = run_fitter(aam, name, data, protocols, max_iters, log,
                                              p1_stride=stride)
        except Exception as exc:  # a failing fitter is a result, not a crash
            result["fits"][name] = {"error": f"{type(exc).__name__}: {exc}"}
        log(f"{name} done in {time.perf_counter() - t0:.1f} s")
    tmp = args.out.with_suffix(".tmp")
    tmp.write_text(json.dumps(result), encoding="utf-8")
    os.replace(tmp, args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
