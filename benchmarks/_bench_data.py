"""Shared data preparation for ``fit_vs_menpofit.py`` and ``_menpofit_side.py``.

Both sides of the benchmark read the same ``bench_data.npz`` written here, so they
see exactly the same pixels, training shapes, test frames and initial shapes. This
module imports only numpy (plus PyAV when it decodes video), so the menpofit side
(its own venv, numpy < 2) can import the loaders and measures from it too.

Conventions are the project's: points are ``(x, y)`` float64, 0-based, centre of the
top-left pixel at (0, 0); images are ``(H, W, 3)`` uint8 RGB.
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

import numpy as np

from _data import SHARED_DATA  # the one locator of ../shared/data ($AAM_SHARED_DATA); numpy only

ROOT = Path(__file__).resolve().parent.parent
VIDEO_DIR = SHARED_DATA / "grid" / "s1"
LANDMARK_DIR = SHARED_DATA / "landmarks"
OUT_DIR = Path(__file__).resolve().parent / "out"
DATA_PATH = OUT_DIR / "bench_data.npz"

# The data menpofit 0.7.1 was measured on (see benchmarks/README.md).
TRAIN_CLIPS = ("pripzn", "swwv9a", "lgbs8p", "bbaz5s", "swwj1a", "swiu6p")
UNSEEN_CLIPS = ("bbaf2n", "lrbr4n")
ALL_CLIPS = TRAIN_CLIPS + UNSEEN_CLIPS
TRAIN_STEP = 5          # frames 0, 5, ..., 70 of each training clip
TRAIN_LAST = 70
N_FRAMES = 75

# Model size (both sides).
N_SCALES = 2
SCALES = (0.5, 1.0)
REFERENCE_PIXELS = 9000
SHAPE_VARIANCE = 0.95
TEXTURE_VARIANCE = 0.95
MAX_ITERS = 30           # over both scales (menpofit: 15 + 15)

# P1: fixed-seed random similarity perturbation of the reference shape, each amount
# drawn uniformly within +-its bound (a normal's tails would start some fits far outside
# any fitter's basin and measure the draw, not the fitter).
P1_SEED = 0
P1_SCALE = 0.04            # relative scale: s in [0.96, 1.04]
P1_ROTATION_DEG = 4.0      # rotation in [-4, 4] degrees
P1_TRANSLATION = 0.05      # per axis, in [-0.05, 0.05] * face size

EYE_CORNERS = (36, 45)   # outer eye corners, for the NME


def decode_clip(clip: str) -> np.ndarray:
    """Decode all frames of one s1 clip as ``(n, H, W, 3)`` uint8 RGB (PyAV)."""
    import av  # only the preparing side (our venv) decodes

    path = VIDEO_DIR / f"{clip}.mpg"
    with av.open(str(path)) as container:
        frames = [f.to_ndarray(format="rgb24") for f in container.decode(video=0)]
    return np.stack(frames)


def load_landmarks(clip: str) -> np.ndarray:
    """Reference landmarks of one s1 clip, ``(n, 68, 2)`` float64 (x, y), 0-based."""
    path = LANDMARK_DIR / f"s1_{clip}.landmarks.json"
    with open(path, encoding="utf-8") as f:
        doc = json.load(f)
    pts = np.asarray(doc["points"], dtype=np.float64)
    if pts.shape[1:] != (68, 2):
        raise ValueError(f"{path}: points have shape {pts.shape}, expected (n, 68, 2)")
    return pts


def face_size(points: np.ndarray) -> float:
    """Face size for the perturbation: sqrt of the landmarks' bounding-box area."""
    w, h = points.max(axis=0) - points.min(axis=0)
    return float(math.sqrt(w * h))


def perturb_similarity(points: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Apply a random similarity (about the shape's centroid) to ``points``.

    Scale ``1 + U(-0.04, 0.04)``, rotation ``U(-4, 4)`` degrees, translation
    ``U(-0.05, 0.05) * face size`` per axis: the P1 initial shapes.
    """
    s = 1.0 + P1_SCALE * rng.uniform(-1.0, 1.0)
    theta = math.radians(P1_ROTATION_DEG) * rng.uniform(-1.0, 1.0)
    t = P1_TRANSLATION * face_size(points) * rng.uniform(-1.0, 1.0, size=2)
    c = points.mean(axis=0)
    rot = np.array([[math.cos(theta), -math.sin(theta)],
                    [math.sin(theta), math.cos(theta)]])
    return (points - c) @ (s * rot).T + c + t


def nme(fitted: np.ndarray, reference: np.ndarray) -> float:
    """Mean point-to-point error / outer-eye-corner distance (points 36 and 45)."""
    fitted = np.asarray(fitted, dtype=np.float64)
    reference = np.asarray(reference, dtype=np.float64)
    iod = np.linalg.norm(reference[EYE_CORNERS[0]] - reference[EYE_CORNERS[1]])
    return float(np.linalg.norm(fitted - reference, axis=1).mean() / iod)


def to_grey(rgb: np.ndarray) -> np.ndarray:
    """ITU-R BT.601 luma in [0, 1], float64 (what menpo's ``as_greyscale`` computes)."""
    rgb = np.asarray(rgb, dtype=np.float64) / 255.0
    return rgb @ np.array([0.2989, 0.5870, 0.1140])


def stats(values) -> dict:
    """Mean, median, p95, max of a list of numbers (NaN-free), rounded for the JSON."""
    v = np.asarray(list(values), dtype=np.float64)
    if v.size == 0:
        return {"n": 0, "mean": None, "median": None, "p95": None, "max": None}
    return {
        "n": int(v.size),
        "mean": float(np.mean(v)),
        "median": float(np.median(v)),
        "p95": float(np.percentile(v, 95)),
        "max": float(np.max(v)),
    }


def prepare(path: Path = DATA_PATH, n_frames: int = N_FRAMES) -> dict:
    """Decode the clips and write everything both sides need to ``path``.

    Parameters
    ----------
    path : Path
        Where to write the ``.npz``.
    n_frames : int
        Test on the first ``n_frames`` frames of every clip (P1 fits each test frame
        among them, P2 tracks frames ``0 .. n_frames-1``). The 90 training frames are
        always the same, whatever ``n_frames``.

    Returns
    -------
    dict
        A summary (counts) for the report.

    Layout of the npz: ``frames`` (N, H, W, 3) uint8 RGB of every frame used (the
    training frames first in clip order, then the rest), ``clip`` (N,) clip index into
    ``clips``, ``index`` (N,) frame index in its clip, ``train`` (N,) bool,
    ``reference`` (N, 68, 2) reference landmarks, ``init_p1`` (N, 68, 2) P1 initial
    shapes, ``meta`` a JSON string of the settings.
    """
    if not 1 <= n_frames <= N_FRAMES:
        raise ValueError(f"--frames must be in 1..{N_FRAMES}, got {n_frames}")
    rng = np.random.default_rng(P1_SEED)
    frames, clip_idx, frame_idx, train, ref, init = [], [], [], [], [], []
    for ci, clip in enumerate(ALL_CLIPS):
        video = decode_clip(clip)
        lm = load_landmarks(clip)
        if len(video) != len(lm):
            raise ValueError(f"{clip}: {len(video)} decoded frames but {len(lm)} landmark entries")
        if not np.isfinite(lm).all():
            raise ValueError(f"{clip}: reference landmarks have missing frames")
        is_train_clip = clip in TRAIN_CLIPS
        for i in range(len(video)):
            # One draw per frame of every clip in a fixed order, so a frame's P1
            # initial shape does not depend on --frames.
            p1 = perturb_similarity(lm[i], rng)
            is_train = is_train_clip and i % TRAIN_STEP == 0 and i <= TRAIN_LAST
            if not is_train and i >= n_frames:
                continue
            frames.append(video[i])
            clip_idx.append(ci)
            frame_idx.append(i)
            train.append(is_train)
            ref.append(lm[i])
            init.append(p1)
    meta = {
        "clips": list(ALL_CLIPS),
        "train_clips": list(TRAIN_CLIPS),
        "unseen_clips": list(UNSEEN_CLIPS),
        "train_frames": f"0,{TRAIN_STEP},...,{TRAIN_LAST} of each training clip",
        "n_frames_per_clip_tested": n_frames,
        "scales": list(SCALES),
        "reference_pixels": REFERENCE_PIXELS,
        "shape_variance": SHAPE_VARIANCE,
        "texture_variance": TEXTURE_VARIANCE,
        "max_iters": MAX_ITERS,
        "p1": {
            "seed": P1_SEED,
            "distribution": "uniform within +-bound, independent per frame",
            "scale": P1_SCALE,
            "rotation_deg": P1_ROTATION_DEG,
            "translation_face_fraction": P1_TRANSLATION,
            "face_size": "sqrt(bbox width * height) of the reference landmarks",
            "about": "shape centroid",
        },
    }
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp.npz")
    np.savez(
        tmp,
        frames=np.stack(frames),
        clip=np.asarray(clip_idx, dtype=np.int32),
        index=np.asarray(frame_idx, dtype=np.int32),
        train=np.asarray(train, dtype=bool),
        reference=np.stack(ref),
        init_p1=np.stack(init),
        meta=np.asarray(json.dumps(meta)),
    )
    os.replace(tmp, path)
    return {"n_frames": len(frames), "n_train": int(np.sum(train)),
            "n_test": int(len(train) - np.sum(train))}


class BenchData:
    """The prepared data, read back (either venv)."""

    def __init__(self, path: Path = DATA_PATH):
        with np.load(path, allow_pickle=False) as z:
            self.frames = z["frames"]
            self.clip = z["clip"]
            self.index = z["index"]
            self.train = z["train"]
            self.reference = z["reference"]
            self.init_p1 = z["init_p1"]
            self.meta = json.loads(str(z["meta"]))
        self.clips = self.meta["clips"]

    @property
    def train_ids(self) -> np.ndarray:
        return np.flatnonzero(self.train)

    @property
    def test_ids(self) -> np.ndarray:
        """Test frames in (clip, index) order."""
        ids = np.flatnonzero(~self.train)
        return ids[np.lexsort((self.index[ids], self.clip[ids]))]

    def clip_sequence(self, ci: int) -> np.ndarray:
        """Row ids of every prepared frame of clip ``ci``, in frame order (for P2).

        Contains the test frames and the training frames among the first frames;
        P2 tracks through consecutive frames ``0 .. n-1`` only.
        """
        ids = np.flatnonzero(self.clip == ci)
        ids = ids[np.argsort(self.index[ids])]
        # consecutive run from frame 0 (training frames past --frames are not tracked)
        n = 0
        while n < len(ids) and self.index[ids[n]] == n:
            n += 1
        return ids[:n]
