"""Benchmark: aamcore's AAM fitters against menpofit 0.7.1, side by side, in one run.

Run with the project's venv (numpy 2)::

    .venv/bin/python benchmarks/fit_vs_menpofit.py --json --save   # benchmarks/results/fit_vs_menpofit.json
    .venv/bin/python benchmarks/fit_vs_menpofit.py --quick          # small subset, a table
    .venv/bin/python benchmarks/fit_vs_menpofit.py --frames 20 --json --save   # the committed setting

What it does (see benchmarks/README.md for the protocol):

1. Prepares the data once into ``benchmarks/out/bench_data.npz`` (``_bench_data.py``):
   the 90 GRID s1 training frames with their reference landmarks, the test frames
   (every other s1 frame, the unseen clips bbaf2n and lrbr4n included) and the P1
   initial shapes (reference shape under a fixed-seed random similarity).
2. Creates, on first run, the separate venv ``benchmarks/.menpofit-venv`` (numpy < 2;
   menpofit is never a dependency of the project) and runs ``_menpofit_side.py`` in it
   as a subprocess: HolisticAAM + LucasKanadeAAMFitter with SIC, Wiberg and
   project-out.
3. Builds our AAM (``aamcore.model.aam.build_aam``) on the same frames and fits the same
   test frames from the same initial shapes with our SIC and fast fitters, in-process.
4. Prints ONE JSON object (``--json``) or a table: NME (mean, p95, max), ms per fit,
   ms per iteration, iterations, for every fitter and protocol, the speed-up of our SIC
   per iteration over menpofit's, the model sizes of both sides and a machine note.

The two sides run one after the other, never at the same time, with the same BLAS /
OpenCV thread limit (``--threads``, 1 by default so that a machine shared with other
work disturbs both sides alike).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
VENV = HERE / ".menpofit-venv"
VENV_PY = VENV / "bin" / "python"

# A set that installs on CPython 3.11 from PyPI (menpo 0.11.1 is a pure-Python sdist:
# no Cython build). opencv-python-headless gives menpo its fast affine warps (it falls
# back to scipy without it); 4.11 is the last line that supports numpy 1.
MENPOFIT_REQUIREMENTS = [
    "menpo==0.11.1",
    "menpofit==0.7.1",
    "numpy==1.26.4",
    "scipy==1.13.1",
    "opencv-python-headless==4.11.0.86",
    "scikit-learn==1.9.1",
    "pandas==3.0.6",
    "matplotlib==3.11.2",
    "pillow==13.0.0",
    "threadpoolctl==3.8.0",
]

QUICK_FRAMES = 6
# SIC on every test frame, P1 and P2. Wiberg costs as much as SIC: P1 on every 3rd test
# frame (170 of 510), enough for its accuracy and speed; project-out (cheap) on all of
# P1. The full set ("sic:p1,p2;wiberg:p1,p2;po:p1,p2") adds ~20 min on a loaded 2-core
# machine.
FULL_MENPOFIT_FITTERS = "sic:p1,p2;wiberg:p1@3;po:p1"
QUICK_MENPOFIT_FITTERS = FULL_MENPOFIT_FITTERS


def log(msg: str) -> None:
    print(f"[bench] {msg}", file=sys.stderr, flush=True)


def _thread_env(threads: int) -> dict:
    env = dict(os.environ)
    if threads > 0:
        for k in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
            env[k] = str(threads)
    return env


# --------------------------------------------------------------------------- venv
def ensure_menpofit_venv(python: str = "python3.11") -> None:
    """Create ``benchmarks/.menpofit-venv`` with menpofit 0.7.1 if it is not usable."""
    check = [str(VENV_PY), "-c", "import menpo, menpofit, numpy; "
             "assert menpofit.__version__ == '0.7.1', menpofit.__version__; "
             "assert numpy.__version__.startswith('1.'), numpy.__version__"]
    if VENV_PY.exists():
        if subprocess.run(check, capture_output=True, cwd=HERE).returncode == 0:
            return
        log("menpofit venv exists but does not import menpofit 0.7.1: reinstalling")
    else:
        log(f"creating {VENV} (first run; needs PyPI, about a minute)")
        exe = python if subprocess.run([python, "--version"], capture_output=True).returncode == 0 \
            else sys.executable
        subprocess.run([exe, "-m", "venv", str(VENV)], check=True)
    pip = [str(VENV_PY), "-m", "pip", "install", "--quiet", "--disable-pip-version-check"]
    subprocess.run(pip + MENPOFIT_REQUIREMENTS, check=True, stdout=sys.stderr)
    subprocess.run(check, check=True, cwd=HERE)


# --------------------------------------------------------------------------- menpofit
def run_menpofit(data_path: Path, fitters: str, threads: int) -> dict:
    out = HERE / "out" / "menpofit_side.json"
    if out.exists():
        out.unlink()
    cmd = [str(VENV_PY), str(HERE / "_menpofit_side.py"), "--data", str(data_path),
           "--out", str(out), "--fitters", fitters, "--threads", str(threads)]
    t0 = time.perf_counter()
    # cwd outside the project so that the venv never imports our package by accident
    proc = subprocess.run(cmd, env=_thread_env(threads), cwd=str(HERE / "out"),
                          stdout=sys.stderr)
    if proc.returncode != 0 or not out.exists():
        raise SystemExit(f"menpofit side failed (exit {proc.returncode}); see its messages above")
    res = json.loads(out.read_text(encoding="utf-8"))
    res["wall_s"] = time.perf_counter() - t0
    return res


# --------------------------------------------------------------------------- ours
def _match_modes(aam, target) -> list:
    """Trim our grey fitting models to ``target`` modes per level (menpofit's counts).

    Both sides keep 95 % of the variance, but of slightly different data (each its own
    pyramid and interpolation), so the counts can differ by a few modes; the comparison
    wants the same model size. Only ever removes trailing modes (a PCA truncated
    further); a level where ours has fewer modes than the target is left as it is and
    reported. Uses the public dataclasses (``FittingLevel``, ``TextureModel``) only.
    """
    import dataclasses

    notes = []
    for j, (lv, k) in enumerate(zip(aam.levels, target, strict=False)):
        app = lv.appearance
        if app.n_modes > k:
            trimmed = dataclasses.replace(app, components=app.components[:k].copy(),
                                          eigenvalues=app.eigenvalues[:k].copy())
            aam.levels[j] = dataclasses.replace(lv, appearance=trimmed)
            notes.append(f"level {j}: {app.n_modes} -> {k} modes")
        elif app.n_modes < k:
            notes.append(f"level {j}: ours has {app.n_modes} modes, menpofit {k}: left as is")
    return notes


def run_ours(data, threads: int, protocols: dict, match_modes=None) -> dict:
    """Build our AAM and fit with our SIC and fast fitters (the aamcore API, in-process).

    ``match_modes``: per-level appearance mode counts to trim ours to (menpofit's).
    """
    import numpy as np

    import _bench_data as bd
    sys.path.insert(0, str(ROOT))
    import aamcore
    from aamcore.fitting import fitter as fitting
    from aamcore.model.aam import build_aam

    if threads > 0:
        # OPENBLAS_NUM_THREADS etc. were set before numpy loaded; this also covers a
        # BLAS that ignores them.
        try:
            from threadpoolctl import threadpool_limits
            threadpool_limits(threads)
        except ImportError:
            pass
        import cv2
        cv2.setNumThreads(threads)

    train = data.train_ids
    images = [data.frames[i] for i in train]
    shapes = data.reference[train]
    t0 = time.perf_counter()
    aam = build_aam(images, shapes, shape_variance=data.meta["shape_variance"],
                    texture_variance=data.meta["texture_variance"],
                    n_scales=len(data.meta["scales"]),
                    reference_pixels=data.meta["reference_pixels"])
    build_s = time.perf_counter() - t0
    levels = getattr(aam, "levels", None) or []
    natural_modes = [int(lv.appearance.n_modes) for lv in levels]
    mode_notes = _match_modes(aam, match_modes) if match_modes else []
    levels = aam.levels
    size = {
        "n_points": int(aam.full.n_points),
        "scales": [float(lv.scale) for lv in levels],
        "reference_pixels": [int(lv.reference.n_pixels) for lv in levels],
        "shape_modes": int(aam.full.n_modes),
        "global_shape_params": 4,
        "appearance_modes": [int(lv.appearance.n_modes) for lv in levels],
        "appearance_modes_at_95pct": natural_modes,
        "appearance_modes_matched_to_menpofit": mode_notes or bool(match_modes),
        "channels": 1,
        "colour_texture_modes": int(aam.texture.n_modes),
        "build_s": build_s,
    }
    log(f"ours: built in {build_s:.1f} s: {size}")

    n_levels = len(levels) or len(data.meta["scales"])
    # SIC gets menpofit's budget and split (15 + 15 over the two levels), so that its
    # ms per iteration compares like with like (a coarse iteration costs ~1/4 of a
    # full-resolution one); the fast fitter runs with its own defaults.
    sic_iters = tuple([int(data.meta["max_iters"]) // n_levels] * n_levels)
    budgets = {"sic": sic_iters, "fast": None}

    def make_fit(algorithm):
        # A reusable fitter (its per-model precomputation done once) if the module
        # has one, as a tracker would use it; else the contract's fit().
        if algorithm == "sic_fixed":
            # Timing run like menpofit's: all 15 + 15 iterations, no early stop (tol 0),
            # so that ms per iteration has the same mix of coarse and fine iterations;
            # on every 3rd P1 test frame (enough for a time, 1/3 of the cost).
            import inspect
            if not hasattr(fitting, "Fitter") or \
                    "tol" not in inspect.signature(fitting.Fitter).parameters:
                return None
            f = fitting.Fitter(aam, "sic", max_iters=sic_iters, tol=0.0)
            return lambda img, init: f.fit(img, init)
        mi = budgets.get(algorithm)
        if hasattr(fitting, "get_fitter"):
            f = fitting.get_fitter(aam, algorithm)
            return lambda img, init: f.fit(img, init, max_iters=mi)
        return lambda img, init: fitting.fit(aam, img, init, algorithm=algorithm, max_iters=mi)

    def one(fit, i, init):
        c, t = time.process_time(), time.perf_counter()
        r = fit(data.frames[i], init)
        dt, dc = time.perf_counter() - t, time.process_time() - c
        li = [int(v) for v in getattr(r, "level_iters", ())]
        return np.asarray(r.points, dtype=np.float64), dt, dc, int(r.n_iters), li

    # Our NME (aamcore.fitting.measures) and the benchmark's (_bench_data, used for both sides)
    # must be the same measure: check on the P1 initial shapes.
    nme_check = None
    try:
        from aamcore.fitting import measures
        ids = data.test_ids
        ours_nme = np.asarray(measures.nme(data.init_p1[ids], data.reference[ids]))
        bench_nme = np.array([bd.nme(data.init_p1[i], data.reference[i]) for i in ids])
        nme_check = float(np.max(np.abs(ours_nme - bench_nme)))
    except (ImportError, AttributeError):
        pass

    fits = {}
    for algorithm, prots in protocols.items():
        fit = make_fit(algorithm)
        if fit is None:
            log(f"ours: {algorithm} not available in this aamcore.fitting.fitter; skipped")
            continue
        i0 = data.test_ids[0]
        one(fit, i0, data.init_p1[i0])  # warm-up, not recorded
        out = {}
        t_alg = time.perf_counter()
        stride = 1
        for tok in prots:
            if tok.startswith("p1@"):
                stride = max(int(tok[3:]), 1)
        prots = [tok.partition("@")[0] for tok in prots]
        if "p1" in prots:
            recs = []
            for i in data.test_ids[::stride]:
                pts, dt, dc, it, li = one(fit, i, data.init_p1[i])
                recs.append({"row": int(i), "nme": bd.nme(pts, data.reference[i]),
                             "ms": dt * 1e3, "cpu_ms": dc * 1e3, "iters": it,
                         "level_iters": li})
            out["p1"] = recs
        if "p2" in prots:
            recs = []
            for ci in range(len(data.clips)):
                seq = data.clip_sequence(ci)
                prev = data.init_p1[seq[0]]
                for i in seq:
                    pts, dt, dc, it, li = one(fit, i, prev)
                    prev = pts
                    if not data.train[i]:
                        recs.append({"row": int(i), "nme": bd.nme(pts, data.reference[i]),
                                     "ms": dt * 1e3, "cpu_ms": dc * 1e3, "iters": it,
                         "level_iters": li})
            out["p2"] = recs
        fits[algorithm] = out
        log(f"ours: {algorithm} done in {time.perf_counter() - t_alg:.1f} s")
    try:
        from threadpoolctl import threadpool_info
        blas = [{k: d.get(k) for k in ("internal_api", "version", "num_threads", "architecture")}
                for d in threadpool_info()]
    except ImportError:
        blas = None
    import cv2
    git = {}
    try:
        git["commit"] = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT,
                                       capture_output=True, text=True).stdout.strip() or None
        dirty = subprocess.run(["git", "status", "--porcelain", "--", "aamcore"], cwd=ROOT,
                               capture_output=True, text=True).stdout.split("\n")
        git["aamcore_uncommitted"] = [ln[3:] for ln in dirty if ln.strip()]
    except OSError:
        pass
    return {"model": size, "fits": fits, "blas": blas, "cv2_threads": cv2.getNumThreads(),
            "git": git,
            "nme_max_abs_diff_vs_aamcore_measures": nme_check,
            "max_iters_per_level": {k: (list(v) if v else "fitter default")
                                    for k, v in budgets.items()},
            "versions": {"python": platform.python_version(), "numpy": np.__version__,
                         "aamcore": getattr(aamcore, "__version__", None)}}


# --------------------------------------------------------------------------- summary
def _level_means(recs):
    li = [r.get("level_iters") or [] for r in recs]
    n = max((len(x) for x in li), default=0)
    if n == 0 or any(len(x) != n for x in li):
        return None
    return [sum(x[k] for x in li) / len(li) for k in range(n)]


def summarise(recs) -> dict:
    import _bench_data as bd

    if isinstance(recs, dict) and "error" in recs:
        return {"error": recs["error"]}
    nme = [r["nme"] for r in recs]
    ms = [r["ms"] for r in recs]
    cpu = [r.get("cpu_ms", float("nan")) for r in recs]
    iters = [r["iters"] for r in recs]
    total_iters = sum(iters)
    e = bd.stats(nme)
    return {
        "n": len(recs),
        "nme_mean": e["mean"], "nme_median": e["median"], "nme_p95": e["p95"], "nme_max": e["max"],
        "ms_per_fit": sum(ms) / len(ms) if ms else None,
        "ms_per_fit_median": bd.stats(ms)["median"],
        "ms_per_iter": sum(ms) / total_iters if total_iters else None,
        "cpu_ms_per_iter": sum(cpu) / total_iters if total_iters else None,
        # CPU time / wall time of the fits: ~1 on an idle machine with 1 thread; lower
        # when other processes take the cores (the wall-clock figures grow by 1/this).
        "cpu_share": sum(cpu) / sum(ms) if ms and sum(ms) > 0 else None,
        "iters_mean": total_iters / len(iters) if iters else None,
        "iters_max": max(iters) if iters else None,
        # mean iterations per pyramid level, coarse to fine (the cost of an iteration
        # differs ~4x between levels, so ms_per_iter only compares like with like)
        "level_iters_mean": _level_means(recs),
        "fits_per_s": 1e3 * len(ms) / sum(ms) if ms else None,
    }


def machine_note(threads: int, t_start: float, load_start) -> dict:
    try:
        cpu = next((ln.split(":", 1)[1].strip() for ln in open("/proc/cpuinfo")
                    if ln.startswith("model name")), platform.processor())
    except OSError:
        cpu = platform.processor()
    load_end = os.getloadavg() if hasattr(os, "getloadavg") else None
    return {
        "cpu": cpu,
        "cores": os.cpu_count(),
        "threads_per_side": threads if threads > 0 else "library defaults",
        "load_avg_1_5_15_start": [round(x, 2) for x in load_start] if load_start else None,
        "load_avg_1_5_15_end": [round(x, 2) for x in load_end] if load_end else None,
        "wall_s": round(time.time() - t_start, 1),
        "date_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "note": ("The two sides run one after the other in the same run, with the same "
                 "thread limit. Times are wall-clock per fit; other processes on the "
                 "machine slow both sides (see the load averages): compare the two sides "
                 "of one run, not runs of different days."),
    }


def build_report(data, menpofit: dict | None, ours: dict | None, threads, t_start, load_start):
    import _bench_data as bd  # noqa: F401

    rep: dict = {"benchmark": "fit_vs_menpofit", "n_train": int(len(data.train_ids)),
                 "n_test": int(len(data.test_ids)),
                 "n_frames_per_clip_tested": data.meta["n_frames_per_clip_tested"],
                 "protocol": {"p1": data.meta["p1"],
                              "p2": "each clip tracked from frame 0 (its P1 initial shape); "
                                    "every later frame starts from the previous frame's fit; "
                                    "training frames are fitted in the chain but not scored",
                              "nme": "mean point-to-point error / outer-eye-corner distance "
                                     "(36-45), test frames only",
                              "max_iters_total": data.meta["max_iters"]}}
    m_s = {}
    if menpofit is not None:
        for name, d in menpofit["fits"].items():
            if "error" in d:
                m_s[name] = {"error": d["error"]}
                continue
            for p, recs in d.items():
                m_s[f"{name}_{p}"] = summarise(recs)
        rep["menpofit"] = {"model": menpofit["model"], "versions": menpofit["versions"],
                           "blas": menpofit.get("blas"), "summary": m_s,
                           "max_iters_per_scale": menpofit.get("max_iters_per_scale"),
                           "p1_every_kth_test_frame": menpofit.get("p1_stride"),
                           "wall_s": round(menpofit.get("wall_s", 0.0), 1),
                           "reused_from_earlier_run": bool(menpofit.get("reused"))}
    o_s = {}
    if ours is not None:
        for name, d in ours["fits"].items():
            for p, recs in d.items():
                o_s[f"{name}_{p}"] = summarise(recs)
        rep["ours"] = {"model": ours["model"], "versions": ours["versions"], "summary": o_s,
                       "blas": ours.get("blas"), "cv2_threads": ours.get("cv2_threads"),
                       "git": ours.get("git"),
                       "nme_max_abs_diff_vs_aamcore_measures":
                           ours.get("nme_max_abs_diff_vs_aamcore_measures"),
                       "max_iters_per_level": ours["max_iters_per_level"]}

    def g(side, key, field):
        v = side.get(key, {})
        return v.get(field) if isinstance(v, dict) else None

    # Headline numbers (flat, for scripts and the README).
    head = {}
    for side, s in (("menpofit", m_s), ("ours", o_s)):
        for key in sorted(s):
            for field, name in (("nme_mean", "nme"), ("nme_p95", "nme_p95"),
                                ("nme_max", "nme_max"), ("ms_per_iter", "ms_per_iter"),
                                ("cpu_ms_per_iter", "cpu_ms_per_iter"),
                                ("ms_per_fit", "ms_per_fit"), ("iters_mean", "iters")):
                alg, p = key.rsplit("_", 1)
                head[f"{side}_{alg}_{name}_{p}"] = g(s, key, field)
    # Per iteration: menpofit SIC (always 15 + 15) against our SIC run the same way
    # (sic_fixed: 15 + 15, no early stop); "as_run" uses our SIC with its convergence
    # test, whose iterations are mostly coarse ones (cheaper), so it flatters us.
    mi = g(m_s, "sic_p1", "ms_per_iter")
    oi = g(o_s, "sic_fixed_p1", "ms_per_iter") or g(o_s, "sic_p1", "ms_per_iter")
    oi_run = g(o_s, "sic_p1", "ms_per_iter")
    mf = g(m_s, "sic_p1", "ms_per_fit")
    of_ = g(o_s, "sic_p1", "ms_per_fit")
    ff = g(o_s, "fast_p1", "ms_per_fit")
    rep_head = {
        "speedup_sic_per_iter": (mi / oi) if mi and oi else None,
        "speedup_sic_per_iter_basis": ("ours sic_fixed (15+15 iterations, no early stop)"
                                       if g(o_s, "sic_fixed_p1", "ms_per_iter")
                                       else "ours sic as run (early stop)"),
        "speedup_sic_per_iter_as_run": (mi / oi_run) if mi and oi_run else None,
        "speedup_sic_per_fit": (mf / of_) if mf and of_ else None,
        "speedup_fast_vs_menpofit_sic_per_fit": (mf / ff) if mf and ff else None,
    }
    # P2 per-iteration speed-up too (the same measure on the tracking protocol).
    mi2, oi2 = g(m_s, "sic_p2", "ms_per_iter"), g(o_s, "sic_p2", "ms_per_iter")
    rep_head["speedup_sic_per_iter_p2_as_run"] = (mi2 / oi2) if mi2 and oi2 else None
    # The same ratio on process CPU time, which other load on the machine disturbs less.
    mc = g(m_s, "sic_p1", "cpu_ms_per_iter")
    oc = g(o_s, "sic_fixed_p1", "cpu_ms_per_iter") or g(o_s, "sic_p1", "cpu_ms_per_iter")
    rep_head["speedup_sic_per_iter_cpu"] = (mc / oc) if mc and oc else None
    rep_head.update(head)
    rep = {**rep_head, **rep}
    rep["machine"] = machine_note(threads, t_start, load_start)
    return rep


def table(rep: dict) -> str:
    lines = [f"{'side/fitter/protocol':28s} {'n':>4s} {'NME mean':>9s} {'p95':>7s} {'max':>7s} "
             f"{'ms/fit':>8s} {'ms/iter':>8s} {'cpu/it':>7s} {'iters':>6s}"]
    for side in ("menpofit", "ours"):
        for key, s in rep.get(side, {}).get("summary", {}).items():
            if "error" in s:
                lines.append(f"{side + ' ' + key:28s} error: {s['error']}")
                continue
            lines.append(f"{side + ' ' + key:28s} {s['n']:4d} {s['nme_mean']:9.4f} {s['nme_p95']:7.4f} "
                         f"{s['nme_max']:7.4f} {s['ms_per_fit']:8.1f} {s['ms_per_iter']:8.2f} "
                         f"{s['cpu_ms_per_iter']:7.2f} "
                         f"{s['iters_mean']:6.1f}")
    sp = rep.get("speedup_sic_per_iter")
    lines.append(f"speedup_sic_per_iter: {sp:.2f}" if sp else "speedup_sic_per_iter: n/a")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description="aamcore AAM fitters vs menpofit 0.7.1 on GRID s1.")
    ap.add_argument("--json", action="store_true", help="print one JSON object (else a table)")
    ap.add_argument("--quick", action="store_true",
                    help=f"small subset: the first {QUICK_FRAMES} frames of every clip, fewer "
                         "menpofit runs")
    ap.add_argument("--frames", type=int, default=None,
                    help="test on the first N frames of every clip (default: all 75)")
    ap.add_argument("--threads", type=int, default=1,
                    help="BLAS / OpenCV threads for each side (0: the libraries' defaults)")
    ap.add_argument("--skip-menpofit", action="store_true", help="run our side only")
    ap.add_argument("--skip-ours", action="store_true", help="run the menpofit side only")
    ap.add_argument("--reuse-menpofit", action="store_true",
                    help="development: reuse benchmarks/out/menpofit_side.json of an earlier "
                         "run on the same data instead of rerunning menpofit")
    ap.add_argument("--no-match-modes", action="store_true",
                    help="keep our 95 %% appearance mode counts instead of trimming them to "
                         "menpofit's")
    ap.add_argument("--menpofit-fitters", default=None,
                    help=f"menpofit runs, e.g. '{FULL_MENPOFIT_FITTERS}'")
    ap.add_argument("--save", action="store_true",
                    help="write benchmarks/results/fit_vs_menpofit.json (with provenance)")
    args = ap.parse_args(argv)

    sys.path.insert(0, str(HERE))
    import _results
    bench = _results.Run("fit_vs_menpofit")
    t_start = time.time()
    load_start = os.getloadavg() if hasattr(os, "getloadavg") else None
    if args.threads > 0:
        # Before numpy loads in this process, so that its BLAS starts limited too.
        os.environ.update({k: v for k, v in _thread_env(args.threads).items()
                           if k.endswith("_NUM_THREADS")})
    sys.path.insert(0, str(HERE))
    import _bench_data as bd

    n_frames = args.frames or (QUICK_FRAMES if args.quick else bd.N_FRAMES)
    log(f"preparing data (first {n_frames} frames of every clip) -> {bd.DATA_PATH}")
    counts = bd.prepare(bd.DATA_PATH, n_frames)
    log(f"prepared: {counts}")
    data = bd.BenchData(bd.DATA_PATH)

    menpofit, fitters = None, None
    if not args.skip_menpofit:
        ensure_menpofit_venv()
        fitters = args.menpofit_fitters or (QUICK_MENPOFIT_FITTERS if args.quick
                                            else FULL_MENPOFIT_FITTERS)
        side_json = HERE / "out" / "menpofit_side.json"
        if args.reuse_menpofit and side_json.exists():
            log(f"reusing {side_json} (not a side-by-side run)")
            menpofit = json.loads(side_json.read_text(encoding="utf-8"))
            menpofit["reused"] = True
        else:
            log(f"menpofit side: {fitters}")
            menpofit = run_menpofit(bd.DATA_PATH, fitters, args.threads)
    ours = None
    if not args.skip_ours:
        target = None
        if menpofit is not None and not args.no_match_modes:
            target = menpofit["model"]["appearance_modes"]
        ours = run_ours(data, args.threads, {"sic": ("p1", "p2"), "fast": ("p1", "p2"),
                                             "sic_fixed": ("p1@3",)},
                        match_modes=target)
    rep = build_report(data, menpofit, ours, args.threads, t_start, load_start)
    rep["setting"] = {"frames_per_clip": n_frames, "quick": bool(args.quick),
                      "menpofit_fitters": fitters if menpofit is not None else None,
                      "threads": args.threads, "match_modes": not args.no_match_modes}
    mv = (menpofit or {}).get("versions", {})
    doc = bench.finish(rep, save=args.save, print_json=args.json,
                       versions_override={f"menpofit_venv_{k}": v for k, v in mv.items()})
    if not args.json:
        print(table(doc["result"]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
