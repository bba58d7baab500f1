"""Benchmark: transfer quality as a viewer sees it, measured from outside (issue 17).

Run with the project's venv::

    .venv/bin/python benchmarks/transfer_quality.py --json > benchmarks/out/transfer_quality.json
    .venv/bin/python benchmarks/transfer_quality.py --fresh     # rebuild the projects first
    .venv/bin/python benchmarks/transfer_quality.py --methods sparse --no-wild   # quick

What it does:

1. Projects, under ``benchmarks/out/quality/`` (rebuilt with ``--fresh`` or when missing):
   ``demo``, a copy of ``projects/demo`` run through ``aamcore run`` (s1 -> s23, unseen
   clips bbaf2n and lrbr4n); ``wild``, the pair d3 (source) -> d18 (target) of
   ``../shared/data/wild``, made with ``aamcore init`` + ``import-landmarks`` (every 10th
   frame of the reference landmarks as annotations, all of them as reference) + ``run``.
2. For every clip and method (theobald, ridge, sparse, gp, the mean predictor, each with
   its default mouth width, and ``sparse:mapped``: sparse with
   ``Transfer(mouth_width="mapped")``, the mapped lower face as it is; ``--methods``
   also takes ``sparse:eyes``, sparse with ``eye_opening="geometric"``) the
   transfer is exported (``pipeline.transfer_clip``, the stored track, like
   ``aamcore transfer``), and an independent landmarker, dlib's 68-point predictor
   (``_dlib_side.py``, in its own venv ``benchmarks/.quality-venv``: dlib-bin and
   face-recognition-models, non-commercial licence, never imported by aamcore), marks every
   exported frame.
3. Signals on the similarity-normalised shape (outer eye corners at (+-0.5, 0)): lip opening
   (inner lips), eye opening (lids), mouth width (48-54), chin to nose tip (8-30), brow raise
   (brow middles 19/24 to their eye's centre); Pearson r of the export's against the
   source's reference landmarks.
4. A/V sync: the lag (frames, |lag| <= 5, i.e. 200 ms at 25 fps) maximising the
   cross-correlation of the mouth opening with the audio's log-RMS envelope (per video
   frame), for the export (its own audio track) and for the source (reference landmarks,
   source clip's audio).
5. Blink depth: relative closure ``1 - min / median`` of the eye opening, result over source.
6. Sharpness: variance of the Laplacian (grey) inside the face polygon (jaw + brows, shrunk
   by 15 %), median over the export's frames over the median over the real target scene
   frames (the frames the face is put into, with their reference landmarks).
7. Colour at the mask edge (method sparse, from the in-process stream, so the mask is known):
   ``ring_delta_e``: CIE76 distance between the mean Lab colour of the result and of the
   scene on the ring just inside the mask edge (alpha = 1, within 3 blur sigmas of alpha < 1);
   ``edge_step``: |mean Lab inside - outside| across the edge for the result, minus the same
   for the scene itself (0 = no step beyond the scene's own shading).
8. Ceilings (``ceiling``): ``copy``, the source clip written through the export's
   writer and landmarked (a perfect transfer's score: the predictor's own noise under
   the codec), and ``sparse@reference`` / ``sparse:mapped@reference``, the transfer
   driven by the source's reference landmarks instead of its track.
9. The measure's own spread (``spread``, method ``sparse``): the sparse export landmarked
   again with one grey level of seeded noise added to its frames (``--dither`` copies,
   ``_dlib_side.dithered``); per signal the min, median and max r over the undithered
   score and the copies. A score whose spread straddles its target is not decided by it.
10. Speed: ``transfer_fps`` of the export (in-process, stored track: what ``aamcore transfer``
   does after start-up), and the wall clock of the ``aamcore transfer`` command itself
   (start-up, model loading, everything) on each demo clip.

Prints ONE JSON object (``--json``) or a table. Needs ``../shared/data`` and, on first run,
PyPI (for the landmarker's venv).
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(HERE))

import _results  # noqa: E402
from _data import SHARED_DATA  # noqa: E402  (the benchmarks' one data locator: ../shared/data or $AAM_SHARED_DATA)
from aamcore.transfer.blending import face_sharpness  # noqa: E402
from aamcore.transfer.dynamics import blink_closure, signals  # noqa: E402

WILD = SHARED_DATA / "wild"
OUT = HERE / "out" / "quality"
VENV = HERE / ".quality-venv"
VENV_PY = VENV / "bin" / "python"
REQUIREMENTS = ["dlib-bin==20.0.1.post1", "face-recognition-models==0.3.0", "numpy", "av"]
METHODS = ("theobald", "ridge", "sparse", "gp", "mean", "sparse:mapped")
SIGNALS = ("lip", "eye", "width", "chin", "brow")
MAX_LAG = 5
TARGETS = {"lip": 0.96, "eye": 0.9, "width": 0.6, "chin": 0.85, "blink_depth": 0.7, "sharpness_ratio": 0.8}


def log(*a):
    print(*a, file=sys.stderr, flush=True)


# ----------------------------------------------------------------------------- landmarker
def ensure_venv():
    check = [str(VENV_PY), "-c", "import dlib, face_recognition_models, av, numpy"]
    if VENV_PY.exists() and subprocess.run(check, capture_output=True).returncode == 0:
        return
    log(f"creating {VENV} (dlib-bin, face-recognition-models)")
    subprocess.run(["python3", "-m", "venv", str(VENV)], check=True)
    subprocess.run([str(VENV_PY), "-m", "pip", "install", "-q", *REQUIREMENTS], check=True)


def landmark_videos(paths) -> list:
    out = OUT / "dlib_landmarks.npz"
    subprocess.run([str(VENV_PY), str(HERE / "_dlib_side.py"), str(out), *map(str, paths)], check=True)
    with np.load(out) as z:
        return [z[str(i)] for i in range(len(paths))]


# ----------------------------------------------------------------------------- signals
def pearson(x, y):
    ok = np.isfinite(x) & np.isfinite(y)
    x, y = x[ok], y[ok]
    if len(x) < 3 or x.std() < 1e-12 or y.std() < 1e-12:
        return None
    return float(np.corrcoef(x, y)[0, 1])


def audio_envelope(path, n_frames, fps):
    """RMS of the audio in each video frame's interval (mono), or None without audio."""
    import av

    with av.open(str(path)) as c:
        if not c.streams.audio:
            return None
        st = c.streams.audio[0]
        chunks, rate = [], st.rate
        for fr in c.decode(audio=0):
            a = fr.to_ndarray().astype(np.float64)
            if a.ndim == 2 and a.shape[0] > 1 and not fr.format.is_planar:
                a = a.reshape(-1, len(fr.layout.channels)).T
            chunks.append(a.mean(0) if a.ndim == 2 else a)
    s = np.concatenate(chunks)
    hop = rate / fps
    env = np.array([np.sqrt(np.mean(s[int(i * hop):int((i + 1) * hop)] ** 2) + 1e-20) for i in range(n_frames)])
    # Log energy: the raw RMS is dominated by a few loud syllables and its cross-correlation
    # with the mouth is flat (on bbaf2n its argmax jumped between -8 and +4 frames).
    return np.log(np.maximum(env, 1e-4 * env.max()))


def best_lag(signal, env, max_lag=MAX_LAG):
    """Lag L (frames) maximising corr(signal[t], env[t - L]): the mouth follows the sound by L."""
    x = np.asarray(signal, float)
    best, arg = -np.inf, 0
    for L in range(-max_lag, max_lag + 1):
        if L >= 0:
            a, b = x[L:], env[:len(env) - L]
        else:
            a, b = x[:L], env[-L:]
        r = pearson(a, b)
        if r is not None and r > best:
            best, arg = r, L
    return arg, float(best)


def read_frames(path):
    from aamcore.io.video.reader import VideoReader

    with VideoReader(path) as r:
        return list(r.iter_frames())


def lab(img):
    import cv2

    lab = cv2.cvtColor(img, cv2.COLOR_RGB2LAB).astype(np.float64)
    return lab * np.array([100 / 255, 1, 1]) - np.array([0, 128, 128])


def edge_colour(project, clip, method, n_max=None):
    """ring_delta_e and edge_step (see the module docstring), medians over the frames."""
    import cv2

    from aamcore.steps import transfer as steps
    from aamcore.transfer.synthesis import transfer_frames

    transfer = steps.prepare_transfer(project, method)
    track, _ = steps.tracked_landmarks(project, project.source, clip)
    n = track.n_frames
    params = (track.frame_params(i) for i in range(n))
    scene = steps._scene(project, steps.scene_landmarks(project, None))
    scene_frames = []

    def keep(it):
        for image, pts in it:
            scene_frames.append(image)
            yield image, pts

    ring_de, steps = [], []
    for i, res in enumerate(transfer_frames(transfer, params, keep(scene))):
        if n_max and i >= n_max:
            break
        a = res.mask
        if not (a > 0).any():
            continue
        sig = transfer.sigma(res.points)
        w = max(int(round(3 * sig)), 2)
        k = np.ones((2 * w + 1, 2 * w + 1), np.uint8)
        full = (a >= 1).astype(np.uint8)
        some = (a > 0).astype(np.uint8)
        inner = full.astype(bool) & ~cv2.erode(full, k).astype(bool)
        outer = cv2.dilate(some, k).astype(bool) & ~some.astype(bool)
        sc = scene_frames[min(i, len(scene_frames) - 1)]
        L_res, L_sc = lab(res.image), lab(sc)
        ring_de.append(float(np.linalg.norm(L_res[inner].mean(0) - L_sc[inner].mean(0))))
        step_res = np.linalg.norm(L_res[inner].mean(0) - L_res[outer].mean(0))
        step_sc = np.linalg.norm(L_sc[inner].mean(0) - L_sc[outer].mean(0))
        steps.append(float(step_res - step_sc))
    return {"ring_delta_e": float(np.median(ring_de)), "edge_step": float(np.median(steps))}


# ----------------------------------------------------------------------------- projects
def aamcore(*args, check=True):
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    r = subprocess.run([sys.executable, "-m", "aamcore", *map(str, args)], env=env, capture_output=True, text=True)
    if check and r.returncode != 0:
        raise SystemExit(f"aamcore {' '.join(map(str, args))} failed:\n{r.stderr[-2000:]}")
    return r


def make_demo(fresh):
    p = OUT / "demo"
    if fresh and p.exists():
        shutil.rmtree(p)
    if not (p / "mappings").exists() or not any((p / "mappings").glob("*")):
        if p.exists():
            shutil.rmtree(p)
        shutil.copytree(ROOT / "projects" / "demo", p, ignore=shutil.ignore_patterns("exports", "cache"))
        log("aamcore run demo ...")
        t0 = time.perf_counter()
        aamcore("run", p)
        log(f"  {time.perf_counter() - t0:.0f} s")
    return p


def make_wild(fresh):
    p = OUT / "wild"
    if fresh and p.exists():
        shutil.rmtree(p)
    if not (p / "mappings").exists() or not any((p / "mappings").glob("*")):
        if p.exists():
            shutil.rmtree(p)
        log("aamcore init/import/run wild (d3 -> d18) ...")
        t0 = time.perf_counter()
        aamcore("init", p, "--source", "d3", WILD / "d3.mp4", "--target", "d18", WILD / "d18.mp4", "--link")
        for subj in ("d3", "d18"):
            lm = WILD / f"{subj}.landmarks.json"
            aamcore("import-landmarks", p, "--subject", subj, "--clip", subj, lm, "--frames", "every:10")
            aamcore("import-landmarks", p, "--subject", subj, "--clip", subj, lm, "--frames", "all", "--reference")
        aamcore("run", p)
        log(f"  {time.perf_counter() - t0:.0f} s")
    return p


# ----------------------------------------------------------------------------- measuring
def signal_r(sig, src_sig) -> dict:
    """Pearson r of each of :data:`SIGNALS` against the source's."""
    return {k: pearson(sig[k], src_sig[k]) for k in SIGNALS}


def measure_clip(project, clip, methods, out_dir, colour=True, dither=0):
    from aamcore.steps import transfer as pipeline

    src_pts = project.reference_landmarks(project.source, clip)
    info = project.clip(project.source, clip)
    src_path = project.clip_path(project.source, clip)
    src_sig = signals(src_pts, extra=True)
    env_src = audio_envelope(src_path, info.n_frames, info.fps)
    scene_clip, _ = pipeline.parse_onto(project, None)
    scene_frames = read_frames(project.clip_path(project.target, scene_clip))
    scene_pts = project.reference_landmarks(project.target, scene_clip)
    sharp_real = float(np.nanmedian([face_sharpness(f, p) for f, p in zip(scene_frames, scene_pts, strict=False)]))

    videos, speed = [], {}
    for m in methods:
        out = out_dir / f"{clip}_{m.replace(':', '_')}.mp4"
        base, tr = prepare_variant(project, m)
        r = pipeline.transfer_clip(project, clip, out, method=base, transfer=tr)
        speed[m] = r["transfer_fps"]
        videos.append(out)
    # Ceilings (docs/TRANSFER.md "Where the mouth width is lost"): what a perfect result
    # would score, and what the transfer scores without the tracker.
    ceilings = ceiling_videos(project, clip, methods, out_dir)
    t0 = time.perf_counter()
    noisy = [f"{videos[methods.index('sparse')]}@{seed}" for seed in range(dither)] if "sparse" in methods else []
    marks = landmark_videos(videos + [v for _, v in ceilings] + noisy)
    log(f"  dlib on {len(marks)} videos: {time.perf_counter() - t0:.1f} s")
    n, c = len(videos), len(ceilings)
    marks, ceiling_marks, noisy_marks = marks[:n], marks[n:n + c], marks[n + c:]

    res = {"source": {"lag": None, "blink_closure": blink_closure(src_sig["eye"])}, "methods": {}}
    if env_src is not None:
        res["source"]["lag"], res["source"]["lag_corr"] = best_lag(src_sig["lip"], env_src)
    res["source"]["sharpness_real"] = sharp_real
    for m, v, pts in zip(methods, videos, marks, strict=False):
        sig = signals(pts, extra=True)
        row = signal_r(sig, src_sig)
        row["faces_found"] = int(np.isfinite(pts).all((1, 2)).sum())
        env = audio_envelope(v, len(pts), info.fps)
        if env is not None:
            row["lag"], row["lag_corr"] = best_lag(sig["lip"], env)
        row["blink_closure"] = blink_closure(sig["eye"])
        row["blink_depth"] = row["blink_closure"] / res["source"]["blink_closure"]
        frames = read_frames(v)
        sharp = [face_sharpness(f, p) for f, p in zip(frames, pts, strict=False)]
        row["sharpness_ratio"] = float(np.nanmedian(sharp)) / sharp_real
        row["transfer_fps"] = speed[m]
        res["methods"][m] = row
    if noisy_marks:
        scores = [res["methods"]["sparse"]] + [signal_r(signals(pts, extra=True), src_sig) for pts in noisy_marks]
        res["spread"] = {}
        for k in SIGNALS:
            v = [s[k] for s in scores]
            res["spread"][k] = [float(np.min(v)), float(np.median(v)), float(np.max(v))]
    res["ceiling"] = {}
    for (name, _), pts in zip(ceilings, ceiling_marks, strict=True):
        sig = signals(pts, extra=True)
        row = signal_r(sig, src_sig)
        row["width_std_ratio"] = float(np.nanstd(sig["width"]) / np.std(src_sig["width"]))
        res["ceiling"][name] = row
    if colour and "sparse" in methods:
        res["colour"] = edge_colour(project, clip, "sparse")
    return res


def prepare_variant(project, m):
    """``(method, Transfer)`` of a method name with an optional variant after a colon:
    ``sparse:mapped`` (``mouth_width="mapped"``: the mapped lower face as it is),
    ``sparse:eyes`` / ``sparse:eyes-mapped`` (``eye_opening`` geometric / mapped)."""
    from aamcore.steps import transfer as pipeline

    base, _, variant = m.partition(":")
    options = {"mapped": {"mouth_width": "mapped"}, "eyes": {"eye_opening": "geometric"},
               "eyes-mapped": {"eye_opening": "mapped"}, "": {}}
    if variant not in options:
        raise SystemExit(f"unknown variant {variant!r} in {m!r}; choose one of {', '.join(o for o in options if o)}")
    return base, pipeline.prepare_transfer(project, base, **options[variant])


def ceiling_videos(project, clip, methods, out_dir):
    """``[(name, video)]``: the ceilings of what dlib can see on this clip.

    ``copy``: the source clip itself written through the export's writer (H.264, crf 18,
    yuv420p): a perfect transfer, so its r is the most any method can score (the
    predictor's own noise under the codec's few grey levels). ``<method>@reference``
    (for sparse and sparse:mapped when measured): the transfer driven by the source's
    reference landmarks instead of its track, so the tracker's share of a loss shows.
    """
    from aamcore.io.video.reader import VideoWriter
    from aamcore.steps import transfer as pipeline
    from aamcore.transfer.render import transfer_video

    info = project.clip(project.source, clip)
    frames = read_frames(project.clip_path(project.source, clip))
    out = []
    copy = out_dir / f"{clip}_copy.mp4"
    with VideoWriter(copy, info.fps, (frames[0].shape[1], frames[0].shape[0])) as w:
        for f in frames:
            w.write(f)
    out.append(("copy", copy))
    ref = project.reference_landmarks(project.source, clip)
    for m in ("sparse", "sparse:mapped"):
        if m not in methods:
            continue
        base, tr = prepare_variant(project, m)
        v = out_dir / f"{clip}_{m.replace(':', '_')}_reference.mp4"
        scene = pipeline._scene(project, pipeline.scene_landmarks(project, None))
        transfer_video(tr, iter(frames), iter(ref), scene, v, info.fps)
        out.append((f"{m}@reference", v))
    return out


def cli_speed(project, clips, repeats=3):
    """Wall clock of ``aamcore transfer`` (start-up included) per demo clip: frames/s, median."""
    out = {}
    for clip in clips:
        walls = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            aamcore("transfer", project.root, "--clip", clip, "--out", OUT / f"cli_{clip}.mp4", "--overwrite")
            walls.append(time.perf_counter() - t0)
        n = project.clip(project.source, clip).n_frames
        out[clip] = {"wall_s": [round(w, 3) for w in walls], "fps_median": round(n / float(np.median(walls)), 2)}
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    _results.add_arguments(ap)
    ap.add_argument("--fresh", action="store_true", help="rebuild the benchmark projects")
    ap.add_argument("--methods", default=",".join(METHODS))
    ap.add_argument("--no-wild", action="store_true")
    ap.add_argument("--no-cli", action="store_true", help="skip the aamcore transfer wall-clock runs")
    ap.add_argument("--dither", type=int, default=4, metavar="K",
                    help="dithered copies of the sparse export landmarked for the measure's spread (0: none)")
    args = ap.parse_args(argv)
    run = _results.Run("transfer_quality", argv)
    methods = [m for m in args.methods.split(",") if m]
    OUT.mkdir(parents=True, exist_ok=True)
    ensure_venv()
    from aamcore.project.project import Project

    report = {"load_average_start": os.getloadavg(), "clips": {}}
    demo = Project.open(make_demo(args.fresh))
    jobs = [("demo", demo, c) for c in ("bbaf2n", "lrbr4n")]
    if not args.no_wild:
        wild = Project.open(make_wild(args.fresh))
        jobs.append(("wild", wild, "d3"))
    for name, proj, clip in jobs:
        log(f"{name} {clip} ...")
        d = OUT / "exports"
        d.mkdir(exist_ok=True)
        report["clips"][f"{name}:{clip}"] = measure_clip(proj, clip, methods, d, dither=args.dither)
    if not args.no_cli:
        report["cli_transfer"] = cli_speed(demo, ("bbaf2n", "lrbr4n"))
    report["load_average_end"] = os.getloadavg()
    report["targets"] = TARGETS
    run.finish(report, save=args.save, print_json=args.json)
    if not args.json:
        print_table(report)
    return 0


def print_table(report):
    cols = ["lip", "eye", "width", "chin", "brow", "lag", "blink_depth", "sharpness_ratio", "transfer_fps"]
    for key, c in report["clips"].items():
        s = c["source"]
        print(f"\n{key}: source lag {s.get('lag')}, closure {s['blink_closure']:.2f}; colour {c.get('colour')}")
        print(f"{'method':10s}" + "".join(f"{k:>9.9s}" for k in cols))
        for m, row in c["methods"].items():
            vals = [row.get(k) for k in cols]
            print(f"{m:10s}" + "".join(f"{'-':>9s}" if v is None else f"{v:9.3f}" for v in vals))
        for k, (lo, mid, hi) in c.get("spread", {}).items():
            print(f"  spread sparse {k:6s} {lo:.3f} .. {mid:.3f} .. {hi:.3f}")
        for m, row in c.get("ceiling", {}).items():
            print(f"  ceiling {m:24s}" + "".join(f"{k} {row[k]:.3f}  " for k in SIGNALS if row[k] is not None))
    if "cli_transfer" in report:
        print("\naamcore transfer (wall, start-up included):", report["cli_transfer"])
    print("load average:", report["load_average_start"], "->", report["load_average_end"])


if __name__ == "__main__":
    sys.exit(main())
