"""Long-clip transfer benchmark: speed and peak memory of a streaming transfer with export.

Steps:

1. Prepare (the long clip is cached in ``benchmarks/out/``; the models are rebuilt every run):
   - a 10-minute source clip ``long_s1_600s.mp4`` made by looping the 8 GRID s1 clips
     (200 x 3 s), written with :class:`aamcore.io.video.reader.VideoWriter`; its audio is the clips'
     own audio concatenated in step (each clip's audio cut or padded to exactly its 75
     frames).  ``VideoWriter`` copies audio from a video file only, so the concatenated audio
     is first written, with a tiny 16x16 video, to ``long_s1_600s.audio.mp4`` (PyAV), and the
     long clip takes its audio from there;
   - the clip's reference landmarks, looped the same way (``.landmarks.npy``), used ONLY to
     measure the fit's accuracy (never to start or restart it);
   - both subjects' AAMs from the demo project's annotations and the sparse mappings on
     pairs made without the correspondence step (``_data.py``: every source annotated frame
     with the target annotated frame of nearest normalised distance vector).
2. Run the transfer of the first 1 minute and of all 10 minutes, each in its own
   subprocess so that ``ru_maxrss`` is the peak of that run alone: read a frame, fit it
   with the fast fitter, project it, transfer it onto the target's first clip (held on its
   last frame), encode it (H.264 + AAC), next frame.

Initialisation (``--landmarks fast``, the default): a streaming version of
:func:`aamcore.fitting.tracking.track_clip`'s logic, with its default thresholds read from its
signature.  The first frame, and every frame after a lost one, starts from a face
detection (:func:`aamcore.model.detect.detect_face`) with the model's mean shape placed in the
box (:func:`aamcore.model.detect.place_shape` with ``AAM.box_calibration``); failing a detection,
the last good fit, else the mean shape at the image centre.  Later frames start from the
previous fit.  A fit is *diverged* when it fails ``track_clip``'s test (``FitResult.score``
above ``score_limit``; with an older aamcore, the residual above ``error_factor`` x the
median of the last 15 good residuals or the squared Mahalanobis distance above
``shape_factor`` x k); a diverged fit is retried from a detection, and the frame is *lost*
when neither passes.  (``track_clip``'s constant-velocity prediction and its other
fallbacks, the last good frame and the nearest annotation, are left out: a detection is
the only restart.)  The reference landmarks play no
part.  ``--landmarks reference`` uses the reference landmarks as the points (no fitting:
the transfer's own cost).

Usage::

    .venv/bin/python benchmarks/long_clip.py --json --save  # both lengths, fast fitter
    .venv/bin/python benchmarks/long_clip.py --minutes 1 --landmarks reference

Timings are per frame and per stage (``fit``, ``project``, ``transfer`` = mapping + shape +
synthesis + compositing, ``encode``); ``fps_transfer_export`` counts everything but the
fitting (the fitting is reported apart: it belongs to tracking).  BLAS runs single-threaded
(the machine is shared; one thread is also the fastest for these small products).
``--save`` writes ``benchmarks/results/long_clip.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time
from pathlib import Path

# Before numpy: one BLAS thread (see the module docstring).
for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import numpy as np  # noqa: E402

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(HERE))
import _data as D  # noqa: E402
import _results  # noqa: E402

OUT = HERE / "out"
GRID = D.SHARED_DATA / "grid" / "s1"
CLIPS = ("bbaf2n", "bbaz5s", "lgbs8p", "lrbr4n", "pripzn", "swiu6p", "swwj1a", "swwv9a")
FPS = 25
CLIP_FRAMES = 75
MINUTES = 10
LONG = OUT / f"long_s1_{MINUTES * 60}s.mp4"
CARRIER = OUT / f"long_s1_{MINUTES * 60}s.audio.mp4"
LANDMARKS = OUT / f"long_s1_{MINUTES * 60}s.landmarks.npy"
MODELS = OUT / "long_clip_models"


def _rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # KB on Linux


# --------------------------------------------------------------------------- preparation
def _clip_audio(path: Path, rate: int, n: int) -> np.ndarray:
    """A clip's audio as (2, n) float32 at ``rate``, from its first video frame, cut/padded to n."""
    import av

    with av.open(str(path)) as c:
        v = c.streams.video[0]
        start = float(v.start_time * v.time_base) if v.start_time is not None else 0.0
        rs = av.AudioResampler(format="fltp", layout="stereo", rate=rate)
        chunks, first = [], None
        for f in c.decode(c.streams.audio[0]):
            if first is None:
                first = f.time if f.time is not None else start
            for g in rs.resample(f):
                chunks.append(g.to_ndarray())
        for g in rs.resample(None):
            chunks.append(g.to_ndarray())
    a = np.concatenate(chunks, axis=1) if chunks else np.zeros((2, 0), np.float32)
    lead = int(round(((first or start) - start) * rate))
    if lead > 0:
        a = np.concatenate([np.zeros((2, lead), np.float32), a], axis=1)
    elif lead < 0:
        a = a[:, -lead:]
    a = a[:, :n]
    return np.pad(a, ((0, 0), (0, n - a.shape[1]))).astype(np.float32)


def _write_carrier(n_loops: int) -> None:
    """The concatenated audio, with a 16x16 black video of the same length (for VideoWriter)."""
    import av

    rate = 48000
    per_clip = rate * CLIP_FRAMES // FPS
    audio = [_clip_audio(GRID / f"{c}.mpg", rate, per_clip) for c in CLIPS]
    tmp = CARRIER.with_suffix(".tmp.mp4")
    with av.open(str(tmp), "w") as out:
        vs = out.add_stream("libx264", rate=FPS)
        vs.width = vs.height = 16
        vs.pix_fmt = "yuv420p"
        vs.options = {"preset": "ultrafast"}
        as_ = out.add_stream("aac", rate=rate, layout="stereo")
        black = av.VideoFrame.from_ndarray(np.zeros((16, 16, 3), np.uint8), format="rgb24").reformat(format="yuv420p")
        k = a_pts = 0
        for _loop in range(n_loops):
            for ci in range(len(CLIPS)):
                for _ in range(CLIP_FRAMES):
                    black.pts = k
                    k += 1
                    for p in vs.encode(black):
                        out.mux(p)
                a = audio[ci]
                for s in range(0, a.shape[1], 1024):
                    f = av.AudioFrame.from_ndarray(np.ascontiguousarray(a[:, s:s + 1024]), format="fltp",
                                                   layout="stereo")
                    f.sample_rate, f.pts = rate, a_pts
                    a_pts += f.samples
                    for p in as_.encode(f):
                        out.mux(p)
        for st in (vs, as_):
            for p in st.encode(None):
                out.mux(p)
    os.replace(tmp, CARRIER)


def prepare() -> dict:
    """Write the long clip and its landmarks unless already there; rebuild the models."""
    from aamcore.io.video.reader import VideoReader, VideoWriter

    OUT.mkdir(parents=True, exist_ok=True)
    n_loops = MINUTES * 60 * FPS // (CLIP_FRAMES * len(CLIPS))  # 10 min / 24 s = 25 loops
    made = {"clip_cached": LONG.exists() and LANDMARKS.exists()}
    t0 = time.perf_counter()
    if not LANDMARKS.exists():
        ref = [D.landmarks("s1", c) for c in CLIPS]
        np.save(LANDMARKS, np.concatenate(ref * n_loops))
    if not LONG.exists():
        _write_carrier(n_loops)
        frames = []
        for c in CLIPS:
            with VideoReader(GRID / f"{c}.mpg", cache_size=0) as r:
                frames.append(np.stack(list(r.iter_frames())))
        with VideoWriter(LONG, FPS, (360, 288), audio_from=CARRIER, preset="veryfast") as w:
            for _ in range(n_loops):
                for f in frames:
                    for im in f:
                        w.write(im)
        made["clip_seconds"] = round(time.perf_counter() - t0, 1)
    t0 = time.perf_counter()
    MODELS.mkdir(exist_ok=True)
    s, t = D.subject("s1"), D.subject("s23")
    s.aam.save(MODELS / "s1.aam.npz")
    t.aam.save(MODELS / "s23.aam.npz")
    for k, reg in D.maps("sparse").items():
        reg.save(MODELS / f"sparse_{k}.npz")
    clip = D.project().training_clips("s23")[0]
    (MODELS / "maps.json").write_text(json.dumps({
        "source_ratio_mean": s.ratio_mean, "target_ratio_mean": t.ratio_mean,
        "scene_clip": str(D.project().clip_path("s23", clip)),
        "scene_points": D.project().reference_landmarks("s23", clip).tolist(),
        "pairs": int(len(D.nearest_pairs()[0]))}))
    made["models_seconds"] = round(time.perf_counter() - t0, 1)
    return made


class StreamTracker:
    """Frame-by-frame tracking with :func:`aamcore.fitting.tracking.track_clip`'s divergence test and
    re-initialisation from a face detection; nothing is kept but the last fits' residuals.

    The test follows the library's ``track_clip``: with a ``score_limit`` parameter, a fit is
    trusted while ``FitResult.score <= score_limit``; with ``error_factor`` / ``shape_factor``
    (older aamcore), the residual and Mahalanobis tests.  Defaults are read from its signature.
    """

    def __init__(self, aam, fitter):
        import inspect

        from aamcore.fitting.tracking import track_clip

        defaults = inspect.signature(track_clip).parameters
        self.aam, self.fitter = aam, fitter
        if "score_limit" in defaults:
            self.test = {"rule": "FitResult.score <= score_limit",
                         "score_limit": float(defaults["score_limit"].default)}
        else:
            self.test = {"rule": "residual <= error_factor x recent median and Mahalanobis <= shape_factor x k",
                         "error_factor": float(defaults["error_factor"].default),
                         "shape_factor": float(defaults["shape_factor"].default)}
        self.sigma = np.sqrt(aam.full.eigenvalues)
        self.train_err = float(np.median(aam.levels[-1].residuals))
        self.recent: list = []
        self.prev = None
        self.last_good = None
        self.counts = {"detection_starts": 0, "no_face_found": 0, "diverged": 0, "lost": 0,
                       "fit_failed": 0}

    def _limit(self) -> float:
        ref = float(np.median(self.recent[-15:])) if len(self.recent) >= 3 else 2.0 * self.train_err
        return self.test["error_factor"] * ref

    def _bad(self, r) -> bool:
        if "score_limit" in self.test:
            return not (r.score <= self.test["score_limit"])
        return (r.error > self._limit()
                or float(((r.p / self.sigma) ** 2).sum()) > self.test["shape_factor"] * len(self.sigma))

    def _detection_start(self, image):
        from aamcore.model.detect import detect_face, place_shape

        self.counts["detection_starts"] += 1
        box = detect_face(image)
        if box is not None:
            return place_shape(self.aam.full.mean, box, self.aam.box_calibration)
        self.counts["no_face_found"] += 1
        if self.last_good is not None:
            return self.last_good
        h, w = image.shape[:2]
        return self.aam.full.mean - self.aam.full.mean.mean(0) + [w / 2, h / 2]

    def _fit(self, image, start):
        from aamcore.errors import AamError

        try:
            r = self.fitter.fit(image, start)
        except (AamError, FloatingPointError, np.linalg.LinAlgError):
            self.counts["fit_failed"] += 1
            return None
        return r if np.isfinite(r.points).all() and np.isfinite(r.error) else None

    def __call__(self, image) -> np.ndarray:
        tried = []
        if self.prev is not None:
            tried.append(self._fit(image, self.prev))
        if not tried or tried[0] is None or self._bad(tried[0]):
            if tried:
                self.counts["diverged"] += 1
            tried.append(self._fit(image, self._detection_start(image)))
        tried = [r for r in tried if r is not None]
        ok = [r for r in tried if not self._bad(r)]
        if not tried:  # every fit raised: keep the start (never the reference)
            self.counts["lost"] += 1
            self.prev = None
            return self.last_good if self.last_good is not None else self._detection_start(image)
        best = min(ok or tried, key=lambda r: r.error)
        if ok:
            self.recent.append(best.error)
            self.recent = self.recent[-15:]
            self.prev = self.last_good = best.points
        else:
            self.counts["lost"] += 1
            self.prev = None  # a lost frame does not seed the next one
        return best.points


# --------------------------------------------------------------------------- one run
class _Rows:
    """Rows of a ``.npy`` array read one at a time from the file.

    Neither loaded nor memory-mapped: the pages of a mapping count in the resident set as they
    are touched, so a mapped 16 MB landmark file would show up as "growth" of the transfer's
    peak memory over a 10-minute clip.
    """

    def __init__(self, path: Path):
        self._f = open(path, "rb")
        version = np.lib.format.read_magic(self._f)
        read_header = np.lib.format.read_array_header_1_0 if version == (1, 0) else \
            np.lib.format.read_array_header_2_0
        shape, fortran, dtype = read_header(self._f)
        assert not fortran
        self.shape, self.dtype, self._start = shape, dtype, self._f.tell()
        self._row = int(np.prod(shape[1:])) * dtype.itemsize

    def __len__(self) -> int:
        return self.shape[0]

    def __getitem__(self, i: int) -> np.ndarray:
        self._f.seek(self._start + int(i) * self._row)
        return np.frombuffer(self._f.read(self._row), self.dtype).reshape(self.shape[1:])


def run(minutes: float, landmarks: str) -> dict:
    """Transfer the first ``minutes`` of the long clip, streaming; returns the measures."""
    from aamcore.fitting.measures import nme
    from aamcore.io.video.reader import VideoReader, probe
    from aamcore.mapping.base import load_regressor
    from aamcore.model.aam import AAM
    from aamcore.transfer.render import export_video
    from aamcore.transfer.synthesis import FrameProjector, Transfer, transfer_frames

    load_before = _results.load_average()
    cfg = json.loads((MODELS / "maps.json").read_text())
    src, tgt = AAM.load(MODELS / "s1.aam.npz"), AAM.load(MODELS / "s23.aam.npz")
    maps = {k: load_regressor(MODELS / f"sparse_{k}.npz") for k in ("u", "l", "t")}
    tr = Transfer(src, tgt, maps, cfg["source_ratio_mean"], cfg["target_ratio_mean"])
    project = FrameProjector(src)
    n = int(round(minutes * 60 * FPS))
    ref = _Rows(LANDMARKS)
    scene_pts = np.asarray(cfg["scene_points"])
    tracker = None
    if landmarks == "fast":
        from aamcore.fitting.fitter import Fitter

        tracker = StreamTracker(src, Fitter(src, "fast"))
    # Each stage accumulates (wall, cpu) seconds: the machine is shared, so wall time alone
    # mixes our cost with other processes' load.
    t_stage = {k: np.zeros(2) for k in ("read", "fit", "project", "transfer", "encode")}

    def now():
        return np.array([time.perf_counter(), time.process_time()])

    errs = []
    rss_start = _rss_mb()

    def timed(key, it):
        it = iter(it)
        while True:
            t0 = now()
            try:
                x = next(it)
            except StopIteration:
                return
            t_stage[key] += now() - t0
            yield x

    def source_params(reader):
        for i, image in enumerate(timed("read", reader.iter_frames(0, n))):
            t0 = now()
            if tracker is None:
                pts = np.asarray(ref[i])
            else:
                pts = tracker(image)
            t1 = now()
            if tracker is not None:  # accuracy only: the reference never feeds the tracker
                errs.append(float(nme(pts, np.asarray(ref[i]))))
            t2 = now()
            p = project(image, pts)
            t3 = now()
            t_stage["fit"] += t1 - t0
            t_stage["project"] += t3 - t2
            yield p

    scene_reader = VideoReader(cfg["scene_clip"], cache_size=8)
    scene = ((im, scene_pts[j]) for j, im in enumerate(scene_reader.iter_frames()))
    out_path = OUT / f"long_result_{int(minutes * 60)}s.mp4"
    t0 = now()
    with VideoReader(LONG, cache_size=4) as reader:
        results = timed("transfer", transfer_frames(tr, source_params(reader), scene))

        def frames():
            # The consumer (export_video) runs between a yield and the resume: that gap is
            # the encoding (H.264 + AAC) of the frame just handed over.
            for r in results:
                ty = now()
                yield r.image
                t_stage["encode"] += now() - ty

        written = export_video(frames(), out_path, FPS, audio_from=LONG, preset="veryfast")
    wall, cpu = now() - t0
    scene_reader.close()
    # "transfer" was timed around the whole generator step, which includes reading, fitting and
    # projecting the source frame it pulls: take those out.
    t_stage["transfer"] -= t_stage["read"] + t_stage["fit"] + t_stage["project"]
    info = probe(out_path)
    ms = {k: round(1000 * v[0] / written, 2) for k, v in t_stage.items()}
    ms_cpu = {k: round(1000 * v[1] / written, 2) for k, v in t_stage.items()}
    mine = t_stage["project"] + t_stage["transfer"] + t_stage["encode"] + t_stage["read"]
    return {
        "minutes": minutes, "frames": written, "landmarks": landmarks,
        "load_average_1_5_15": {"before": load_before, "after": _results.load_average()},
        "wall_s": round(wall, 1), "cpu_s": round(cpu, 1),
        "fps_total": round(written / wall, 1),
        "fps_transfer_export": round(written / mine[0], 1),
        "fps_transfer_export_cpu": round(written / mine[1], 1),
        "ms_per_frame": ms, "cpu_ms_per_frame": ms_cpu,
        "peak_rss_mb": round(_rss_mb(), 1), "rss_before_loop_mb": round(rss_start, 1),
        "fit_nme": ({"mean": round(float(np.mean(errs)), 5), "median": round(float(np.median(errs)), 5),
                     "p95": round(float(np.quantile(errs, 0.95)), 5), "max": round(float(np.max(errs)), 5),
                     "frames_over_0.05": int(np.sum(np.asarray(errs) > 0.05))} if errs else None),
        "tracking": tracker.counts if tracker is not None else None,
        "divergence_test": tracker.test if tracker is not None else None,
        "out": str(out_path.relative_to(ROOT)), "out_frames": info.n_frames,
        "out_has_audio": info.has_audio, "out_duration_s": round(info.duration, 2),
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    _results.add_arguments(ap)  # the JSON is always printed; --json is accepted
    ap.add_argument("--minutes", type=float, nargs="*", default=[1, MINUTES])
    ap.add_argument("--landmarks", choices=("fast", "reference"), default="fast",
                    help="fit each frame from the previous with the fast fitter, or use the "
                         "reference landmarks (no fitting)")
    ap.add_argument("--child", choices=("prepare", "run"), help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.child == "prepare":
        print(json.dumps(prepare()))
        return 0
    if a.child == "run":
        print(json.dumps(run(a.minutes[0], a.landmarks)))
        return 0

    def child(*args):
        # Every step in its own process: Linux keeps ru_maxrss across fork + exec, so a
        # parent that had built models would pass its own peak on to the runs.
        p = subprocess.run([sys.executable, __file__, "--child", *args], capture_output=True, text=True,
                           check=False)
        if p.returncode != 0:
            sys.stderr.write(p.stderr)
            raise SystemExit(p.returncode)
        return json.loads(p.stdout.strip().splitlines()[-1])

    bench = _results.Run("long_clip")
    made = child("prepare")
    runs = {f"{m:g}min": child("run", "--minutes", str(m), "--landmarks", a.landmarks) for m in a.minutes}
    peaks = [r["peak_rss_mb"] for r in runs.values()]
    result = {
        "source_clip": str(LONG.relative_to(ROOT)), "source_audio": "concatenated GRID s1 audio",
        "landmarks": a.landmarks,
        "initialisation": (
            "streaming track_clip logic (its divergence test and defaults, see divergence_test): first frame and "
            "every frame after a lost one start from a Haar face detection with the model's mean "
            "shape placed in the box (detect_face + place_shape with box_calibration; no face: the "
            "last good fit, else the mean shape at the image centre); later frames from the previous "
            "fit; a diverged fit is retried from a detection. The reference landmarks are used only "
            "to measure NME, never to start or restart a fit."
            if a.landmarks == "fast" else
            "no fitting: the reference landmarks are the source points (transfer cost only)"),
        "mappings": "sparse, on nearest-distance-vector pairs of the demo annotations (_data.py)",
        "prepared": made, "blas_threads": os.environ.get("OPENBLAS_NUM_THREADS"),
        "runs": runs, "peak_rss_growth_mb": round(max(peaks) - min(peaks), 1),
    }
    bench.finish(result, save=a.save, print_json=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
