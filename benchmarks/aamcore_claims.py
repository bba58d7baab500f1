"""Benchmark: the numbers aamcore's docstrings and comments quote, each measured side by side.

Every entry of the result names the file, quotes the claim, and gives both sides of the
comparison measured in this run (medians over ``--repeats`` interleaved rounds, wall and
CPU = process time of all threads) and their ratio.  Data: the demo project's
annotations (``_data.py``: s1 90 and s23 76 annotated frames, pairs by nearest
normalised distance vector) and the shared GRID clips.

Where a claim is about code that limits BLAS to one thread, the "without" side switches
that limit off for the measurement only (monkeypatching ``aamcore.threads._POOL``, or in an
older layout the model's ``_POOL``, the SSIM module's ``_blas_one_thread`` and
``threadpoolctl.threadpool_limits``, in this process)
and lets OpenBLAS use its default threads (the machine's 2 cores).  Nothing in aamcore is
changed on disk.

Usage: python benchmarks/aamcore_claims.py [--json] [--save] [--repeats 3] [--only NAME ...]
"""

from __future__ import annotations

import argparse
import contextlib
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
sys.path.insert(0, str(HERE))

import _data as D  # noqa: E402
import _results  # noqa: E402


def _conv_gp() -> str:
    """The convolution-process GP's method name ("gp" before issue 17 made that the
    coregionalisation GP and renamed this one "convolution_gp")."""
    from aamcore.mapping.base import METHODS

    return "convolution_gp" if "convolution_gp" in METHODS else "gp"


def timed(fn, n=1):
    t, c = time.perf_counter(), time.process_time()
    for _ in range(n):
        x = fn()
    return x, (time.perf_counter() - t) / n, (time.process_time() - c) / n


def side_by_side(fns: dict, repeats: int, n=1, warmup=False) -> dict:
    """Time each callable ``repeats`` times, interleaved; medians and ratios to the first.

    ``warmup``: one untimed call of each first (lazy caches, first-touch page faults)."""
    if warmup:
        for fn in fns.values():
            fn()
    wall = {k: [] for k in fns}
    cpu = {k: [] for k in fns}
    for _ in range(repeats):
        for k, fn in fns.items():
            _, w, c = timed(fn, n)
            wall[k].append(w)
            cpu[k].append(c)
    med = {k: float(np.median(v)) for k, v in wall.items()}
    medc = {k: float(np.median(v)) for k, v in cpu.items()}
    first = next(iter(fns))
    return {"wall_s": med, "cpu_s": medc, "wall_runs": wall,
            "ratio_wall_to_" + first: {k: med[k] / med[first] for k in fns if k != first},
            "ratio_cpu_to_" + first: {k: medc[k] / medc[first] for k in fns if k != first}}


@contextlib.contextmanager
def no_aamcore_blas_limit():
    """Switch off aamcore's one-thread BLAS limits (model, fitting, tracking, ssim, gp, mappings).

    Today every limit goes through ``aamcore.threads.single_threaded_blas``, which reads the
    module's ``ENABLED`` flag on each call (an earlier layout read ``_POOL`` there); older
    layouts had ``_POOL`` in the model module, a
    private limiter in the SSIM module and ``threadpoolctl.threadpool_limits`` in the GP.
    Whatever of these exists is switched off, and put back afterwards.
    """
    import importlib

    import threadpoolctl

    saved = []

    def patch(module, name, value):
        try:
            mod = importlib.import_module(module)
        except ImportError:
            return
        if hasattr(mod, name):
            saved.append((mod, name, getattr(mod, name)))
            setattr(mod, name, value)

    patch("aamcore.threads", "ENABLED", False)
    patch("aamcore.threads", "_POOL", None)
    patch("aamcore.model.aam", "_POOL", None)
    patch("aamcore.model", "_POOL", None)
    patch("aamcore.correspondence.ssim", "_blas_one_thread", contextlib.nullcontext)
    patch("aamcore.ssim", "_blas_one_thread", contextlib.nullcontext)
    saved.append((threadpoolctl, "threadpool_limits", threadpoolctl.threadpool_limits))
    threadpoolctl.threadpool_limits = lambda *a, **k: contextlib.nullcontext()
    try:
        yield
    finally:
        for mod, name, value in reversed(saved):
            setattr(mod, name, value)


def blas(n):
    from threadpoolctl import threadpool_limits

    return threadpool_limits(n, user_api="blas")


def pair_xy(part):
    s, t = D.subject(D.SOURCE), D.subject(D.TARGET)
    si, ti = D.nearest_pairs()
    k = {"upper": "u", "lower": "l", "texture": "t"}[part]
    X = np.stack([getattr(s.params[i], k) for i in si])
    Y = np.stack([getattr(t.params[j], k) for j in ti])
    return X, Y, np.asarray(ti), [s.ids[i] for i in si], [t.ids[j] for j in ti]


# --------------------------------------------------------------------------- claims
def claim_sparse_cv_threads(r):
    from aamcore.mapping.base import make_regressor

    X, Y, g, _, _ = pair_xy("texture")

    def fit(n):
        def f():
            with blas(n):
                return make_regressor("sparse").fit(X, Y, groups=g)
        return f

    out = side_by_side({"blas_1_thread": fit(1), "blas_2_threads": fit(2)}, r)
    return {"where": "aamcore/threads.py (module docstring: 3-10x; the mappings' cross-validation is one "
                     "of the calls it names) and, before the layout move, pipeline._one_blas_thread",
            "claim": "a multi-threaded OpenBLAS ... measured 14x slower on sparse cross-validation "
                     "on a loaded 2-core machine",
            "what": f"sparse regressor fit with its lambda cross-validation, texture part, "
                    f"{X.shape[0]} nearest pairs, X {X.shape}, Y {Y.shape}", **out}


def claim_gp_threads(r):
    from aamcore.mapping.base import make_regressor

    X, Y, g, _, _ = pair_xy("upper")
    m = _conv_gp()

    def limited():
        return make_regressor(m).fit(X, Y, groups=g)

    def unlimited():
        with no_aamcore_blas_limit():
            return make_regressor(m).fit(X, Y, groups=g)

    out = side_by_side({"limited_1_thread": limited, "unlimited": unlimited}, r)
    return {"where": "aamcore/mapping/gp.py (ConvolutionGP._optimise comment)",
            "claim": "BLAS threads cost more than they give (4x slower on a busy 2-core machine)",
            "what": f"{m} fit with default options, upper part, X {X.shape}, Y {Y.shape}", **out}


def claim_gp_cost(r):
    from aamcore.mapping.base import METHODS, make_regressor
    from aamcore.mapping.evaluation import leave_one_out

    X, Y, g, sid, tid = pair_xy("upper")
    out = {}
    for m in dict.fromkeys(["gp", _conv_gp()]):  # the default gp and the convolution GP
        if m not in METHODS:
            continue
        _, w, c = timed(lambda m=m: make_regressor(m).fit(X, Y, groups=g))
        _, lw, lc = timed(lambda m=m: leave_one_out(m, X, Y, sid, tid))
        out[m] = {"fit_wall_s": w, "fit_cpu_s": c, "loo_wall_s": lw, "loo_cpu_s": lc}
    return {"where": "docs/MAPPING.md (convolution_gp defaults; formerly gp)",
            "claim": "on the demo (66 pairs, 27 upper-face outputs) that trains in about 5 s and its "
                     "leave-one-out in 9 s",
            "what": f"each GP with default options on {X.shape[0]} nearest pairs, upper part, "
                    f"{Y.shape[1]} outputs; one run each",
            **out}


def claim_gp_latent(r):
    from aamcore.mapping.base import make_regressor
    from aamcore.mapping.evaluation import leave_one_out

    X, Y, g, sid, tid = pair_xy("upper")
    out = {}

    def fit(q):
        reg = make_regressor(_conv_gp(), n_latent=q)
        nll, opt = [], reg._optimise

        def record(*a):  # sum the optimum over the output blocks
            best = opt(*a)
            nll.append(best[1])
            return best

        reg._optimise = record
        reg.fit(X, Y, groups=g)
        return float(np.sum(nll)), len(nll)

    for q in (1, 2):
        (nll, blocks), w, c = timed(lambda q=q: fit(q))
        loo, lw, lc = timed(lambda q=q: leave_one_out(_conv_gp(), X, Y, sid, tid, n_latent=q))
        out[f"n_latent_{q}"] = {"neg_log_likelihood": nll, "blocks": blocks,
                                "loo_rmse_params": float(loo.rmse), "fit_wall_s": w, "fit_cpu_s": c,
                                "loo_wall_s": lw, "loo_cpu_s": lc}
    return {"where": "docs/MAPPING.md (gp defaults)",
            "claim": "Q = n_latent = 1 (on the test data Q = 2 reached a higher likelihood but predicted "
                     "held-out pairs worse)",
            "what": f"gp on {X.shape[0]} nearest pairs, upper part: final negative log likelihood (summed "
                    "over blocks when there are several) and leave-one-out RMSE of the target parameters",
            **out}


def claim_build_threads(r):
    from aamcore.model.aam import build_aam
    from aamcore.threads import single_threaded_blas

    images, shapes = [], []
    s = D.project()
    for clip in s.training_clips(D.SOURCE):
        fr = D.demo_frames(D.SOURCE, clip)
        for i, pts in sorted(s.annotations(D.SOURCE, clip).items()):
            images.append(fr[i])
            shapes.append(pts)
    shapes = np.stack(shapes)

    def unlimited():
        with no_aamcore_blas_limit():
            return build_aam(images, shapes)

    out = side_by_side({"limited_1_thread": lambda: build_aam(images, shapes), "unlimited": unlimited}, r)

    def enter():
        with single_threaded_blas():
            pass

    _, w, c = timed(enter, 2000)
    return {"where": "aamcore/threads.py (single_threaded_blas docstring)",
            "claim": "a multi-threaded OpenBLAS spends longer waking and synchronising its threads than "
                     "computing, and on a loaded machine that costs 3-10x.  Entering costs ~20 us.",
            "what": f"build_aam on s1's {len(images)} annotated demo frames, with and without the limit; "
                    "entering single_threaded_blas() (mean of 2000)",
            "enter_us": w * 1e6, "enter_cpu_us": c * 1e6, **out}


def claim_ssim_threads(r):
    from aamcore.correspondence.expression import (
        distance_vector,
        expression_image,
        normalised_distances,
        suggest_reference,
    )
    from aamcore.correspondence.ssim import ssim_matrix

    def eis(sp, clips, n):
        pts = np.concatenate([D.landmarks(sp, c) for c in clips])[:n]
        d = distance_vector(pts)
        return expression_image(normalised_distances(d, d[suggest_reference(pts)]), size=64)

    a, b = eis("s1", D.S1_TRAIN_CLIPS, 150), eis("s23", D.S23_TRAIN_CLIPS, 150)

    def unlimited():
        with no_aamcore_blas_limit():
            return ssim_matrix(a, b, data_range=1.0)

    out = side_by_side({"limited_1_thread": lambda: ssim_matrix(a, b, data_range=1.0),
                        "unlimited": unlimited}, r)
    return {"where": "aamcore/correspondence/ssim.py (module docstring, point 3)",
            "claim": "OpenBLAS's own threads on these small products were 8x slower on the loaded 2-core "
                     "machine (73 s vs 9.2 s, 150 x 150 pairs at 64 px)  [measured on an older version]",
            "what": "this version's ssim_matrix, 150 s1 x 150 s23 EIs at 64 px, with and without its "
                    "one-thread limit", **out}


def claim_texture_pca(r):
    s = D.subject(D.SOURCE)
    aam = s.aam
    tex = np.stack([aam.reference.warp_to_reference(D.demo_frames(D.SOURCE, c)[i], p).ravel()
                    for (c, i), p in zip(s.ids, s.points, strict=True)]).astype(np.float64)
    xc = tex - tex.mean(0)

    def gram():
        with blas(1):
            w, u = np.linalg.eigh(xc @ xc.T)
            return w

    def svd():
        with blas(1):
            return np.linalg.svd(xc, full_matrices=False, compute_uv=True)[1]

    out = side_by_side({"gram_eigh": gram, "svd_wide": svd}, r, warmup=True)
    return {"where": "aamcore/model/texture.py (comment in the PCA)",
            "claim": "Eigen-decomposition of the small M x M Gram matrix rather than an SVD of the wide "
                     "M x D matrix: same modes, ~20x faster with LAPACK on a 2-core machine",
            "what": f"s1's {xc.shape[0]} annotated frames' colour textures, M x D = {xc.shape}, BLAS 1 thread",
            **out}


def claim_float32_instance(r):
    tex = D.subject(D.TARGET).aam.texture
    b64 = np.ascontiguousarray(tex.components, dtype=np.float64)
    b32 = b64.astype(np.float32)
    m64, m32 = tex.mean.astype(np.float64), tex.mean.astype(np.float32)
    t = np.random.default_rng(0).standard_normal(len(b64)) * np.sqrt(tex.eigenvalues)
    t32 = t.astype(np.float32)
    with blas(1):
        out = side_by_side({"float32": lambda: m32 + t32 @ b32, "float64": lambda: m64 + t @ b64}, r, n=200,
                           warmup=True)
        diff = float(np.abs((m32 + t32 @ b32) - (m64 + t @ b64)).max())
    return {"where": "aamcore/transfer/synthesis.py (Transfer.__init__ comment)",
            "claim": "the instance is one (k, D) product per frame, 8x faster than float64 and exact to far "
                     "below one grey level",
            "what": f"s23 texture instance, k x D = {b64.shape}, BLAS 1 thread, mean of 200",
            "max_abs_diff_grey_levels": diff, **out}


def claim_frame_projector(r):
    from aamcore.transfer.synthesis import FrameProjector

    s = D.subject(D.SOURCE)
    aam = s.aam
    proj = FrameProjector(aam)
    frames = [(D.demo_frames(D.SOURCE, c)[i], p) for (c, i), p in list(zip(s.ids, s.points, strict=True))[:30]]

    def full():
        return [aam.project_frame(im, p) for im, p in frames]

    def fast():
        return [proj(im, p) for im, p in frames]

    with blas(1):  # project_frame limits BLAS to one thread itself; FrameProjector does not
        out = side_by_side({"frame_projector": fast, "project_frame": full}, r, warmup=True)
    default = side_by_side({"frame_projector": fast, "project_frame": full}, r, warmup=True)
    a, b = fast(), full()
    dt = max(float(np.abs(x.t - y.t).max()) for x, y in zip(a, b, strict=True))
    du = max(float(np.abs(np.concatenate([x.u, x.l, x.p]) - np.concatenate([y.u, y.l, y.p])).max())
             for x, y in zip(a, b, strict=True))
    return {"where": "docs/TRANSFER.md (Streaming) and aamcore/transfer/synthesis.py (FrameProjector)",
            "claim": "AAM.project_frame with the texture projection in float32 (same u, l, p and "
                     "similarities; t within 1e-4 of a grey level), ~7x cheaper",
            "what": "30 of s1's annotated demo frames (per call = 30 frames); the main comparison with "
                    "BLAS held to one thread for both (as long_clip.py and the pipeline run it); "
                    "'default_blas_threads': the same with OpenBLAS's default threads, where only "
                    "project_frame limits itself to one",
            "max_abs_diff_t": dt, "max_abs_diff_u_l_p": du, **out,
            "default_blas_threads": default}


def claim_x264_preset(r):
    from aamcore.io.video.reader import VideoWriter, probe

    fr = np.concatenate([D.frames("s1", "pripzn"), D.frames("s1", "bbaf2n")])
    sizes = {}

    def enc(preset):
        def f():
            with tempfile.TemporaryDirectory() as tmp:
                p = Path(tmp) / "x.mp4"
                with VideoWriter(p, 25, (fr.shape[2], fr.shape[1]), crf=18, preset=preset) as w:
                    for im in fr:
                        w.write(im)
                sizes[preset] = p.stat().st_size
                assert probe(p).n_frames == len(fr)
        return f

    out = side_by_side({"veryfast": enc("veryfast"), "medium": enc("medium")}, r)
    n = len(fr)
    return {"where": "aamcore/transfer/render.py (export_video docstring)",
            "claim": "at crf 18 it halves x264's cost per frame against medium (3.8 vs 7.4 ms CPU at "
                     "360x288) for files of about the same size",
            "what": f"{n} GRID frames (pripzn + bbaf2n) at 360x288, crf 18, VideoWriter",
            "cpu_ms_per_frame": {k: v * 1e3 / n for k, v in out["cpu_s"].items()},
            "file_bytes": sizes, **out}


def claim_blend_product(r):
    aam = D.subject(D.SOURCE).aam
    W = aam.reference.blend_matrix
    shape = aam.reference.shape
    out = side_by_side({"blend_matrix_at_shape": lambda: W @ shape}, r, n=1000, warmup=True)
    return {"where": "aamcore/fitting/fitter.py (comment on blend_matrix)",
            "claim": "sparse (N, n): pixel positions = W @ shape in ~0.05 ms",
            "what": f"reference blend matrix {W.shape} @ (68, 2), mean of 1000",
            "ms": out["wall_s"]["blend_matrix_at_shape"] * 1e3, **out}


CLAIMS = {
    "sparse_cv_blas_threads": claim_sparse_cv_threads,
    "gp_blas_threads": claim_gp_threads,
    "gp_cost": claim_gp_cost,
    "gp_latent": claim_gp_latent,
    "build_blas_threads": claim_build_threads,
    "ssim_blas_threads": claim_ssim_threads,
    "texture_pca_gram_vs_svd": claim_texture_pca,
    "texture_instance_float32": claim_float32_instance,
    "frame_projector": claim_frame_projector,
    "x264_preset": claim_x264_preset,
    "blend_matrix_product": claim_blend_product,
}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    _results.add_arguments(ap)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--only", nargs="+", choices=sorted(CLAIMS))
    args = ap.parse_args(argv)
    D.require_shared_data()
    D.require_demo()
    run = _results.Run("aamcore_claims")
    out = {}
    for name, fn in CLAIMS.items():
        if args.only and name not in args.only:
            continue
        load0 = _results.load_average()
        out[name] = fn(args.repeats)
        out[name]["load_average_1_5_15"] = {"before": load0, "after": _results.load_average()}
        print(f"[aamcore_claims] {name} done", file=sys.stderr)
    run.finish(out, save=args.save, print_json=args.json)
    if not args.json:
        for name, v in out.items():
            keys = [k for k in v if k.startswith("ratio_")]
            print(name, {k: v[k] for k in keys} or {k: v[k] for k in v if k.endswith("_s")})


if __name__ == "__main__":
    main()
