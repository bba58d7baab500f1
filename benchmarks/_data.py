"""The benchmarks' own data helpers (nothing here comes from ``tests/``).

Two kinds of data:

- **Shared data** (``../shared/data`` beside the repository, or ``$AAM_SHARED_DATA``): the
  GRID clips and the dlib reference landmarks of every frame (see that folder's README).
  Benchmarks may use it; the test suite does not.
- **The bundled demo project** (``projects/demo``): the same GRID clips, the annotations a
  user would have made (every 5th frame of s1's six training clips, every 2nd of s23's two)
  and the reference landmarks.

The demo protocol (``SUBJECTS``): s1's model from frames 0, 5, ..., 70 of pripzn swwv9a
lgbs8p bbaz5s swwj1a swiu6p (90 frames), s23's from frames 0, 2, ..., 74 of priazn lrwp9a
(76 frames); the s1 clips bbaf2n and lrbr4n are unseen.

Importing this module needs only numpy; PyAV and ``aamcore`` are imported when used.
Everything is cached per process.
"""

from __future__ import annotations

import functools
import json
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
SHARED_DATA = Path(os.environ.get("AAM_SHARED_DATA", ROOT.parent / "shared" / "data"))
DEMO = ROOT / "projects" / "demo"

S1_TRAIN_CLIPS = ("pripzn", "swwv9a", "lgbs8p", "bbaz5s", "swwj1a", "swiu6p")
S1_TRAIN_FRAMES = tuple(range(0, 75, 5))
S1_UNSEEN_CLIPS = ("bbaf2n", "lrbr4n")
S23_TRAIN_CLIPS = ("priazn", "lrwp9a")
S23_TRAIN_FRAMES = tuple(range(0, 75, 2))

#: speaker -> (training clips, training frame indices, unseen clips)
SUBJECTS = {
    "s1": (S1_TRAIN_CLIPS, S1_TRAIN_FRAMES, S1_UNSEEN_CLIPS),
    "s23": (S23_TRAIN_CLIPS, S23_TRAIN_FRAMES, ()),
}
SOURCE, TARGET, UNSEEN = "s1", "s23", "bbaf2n"


def require_shared_data() -> None:
    """Exit with a clear message when the shared GRID data is missing."""
    if not ((SHARED_DATA / "grid" / "s1" / "pripzn.mpg").is_file() and (SHARED_DATA / "landmarks").is_dir()):
        raise SystemExit(f"shared data not found under {SHARED_DATA} (GRID clips and landmarks); "
                         "set AAM_SHARED_DATA")


def clip_path(speaker: str, clip: str) -> Path:
    return SHARED_DATA / "grid" / speaker / f"{clip}.mpg"


# --------------------------------------------------------------------------- shared data
@functools.cache
def frames(speaker: str, clip: str) -> np.ndarray:
    """All frames of a GRID clip, (N, H, W, 3) uint8 RGB (PyAV), read-only."""
    import av

    with av.open(str(clip_path(speaker, clip))) as c:
        out = np.stack([f.to_ndarray(format="rgb24") for f in c.decode(video=0)])
    out.setflags(write=False)
    return out


@functools.cache
def landmarks(speaker: str, clip: str) -> np.ndarray:
    """dlib reference landmarks of every frame of a clip, (N, 68, 2) float64, read-only."""
    with open(SHARED_DATA / "landmarks" / f"{speaker}_{clip}.landmarks.json", encoding="utf-8") as f:
        pts = np.asarray(json.load(f)["points"], dtype=np.float64)
    pts.setflags(write=False)
    return pts


def training_set(speaker: str):
    """(images, shapes (M, 68, 2), ids) of a subject's training frames under the demo protocol."""
    clips, idx, _ = SUBJECTS[speaker]
    images, shapes, ids = [], [], []
    for c in clips:
        fr, lm = frames(speaker, c), landmarks(speaker, c)
        for i in idx:
            images.append(fr[i])
            shapes.append(lm[i])
            ids.append((c, i))
    return images, np.stack(shapes), ids


def held_out(speaker: str):
    """Evaluation frames: the non-training frames of the training clips, then every frame
    of the unseen clips; a list of ``(clip, frame indices)``."""
    clips, idx, unseen = SUBJECTS[speaker]
    train = set(idx)
    out = [(c, [i for i in range(len(landmarks(speaker, c))) if i not in train]) for c in clips]
    out += [(c, list(range(len(landmarks(speaker, c))))) for c in unseen]
    return out


def perturb(points: np.ndarray, rng: np.random.Generator, scale=0.04, angle_deg=4.0, shift=0.05):
    """The reference shape under a random similarity about its centroid.

    Scale by ``1 + U(-scale, scale)``, rotate by ``U(-angle, angle)`` degrees and translate
    by ``U(-shift, shift)`` times the face size (the larger side of the shape's bounding
    box) in x and y.  Draw order: scale, angle, translation (the order fit_speed's
    published runs used).
    """
    c = points.mean(0)
    size = np.ptp(points, axis=0).max()
    s = 1 + rng.uniform(-scale, scale)
    a = np.deg2rad(rng.uniform(-angle_deg, angle_deg))
    t = rng.uniform(-shift, shift, 2) * size
    r = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
    return (points - c) @ r.T * s + c + t


# --------------------------------------------------------------------------- demo project
def require_demo() -> None:
    if not (DEMO / "project.json").is_file():
        raise SystemExit(f"demo project not found at {DEMO}")


@functools.cache
def project():
    from aamcore.project.project import Project

    return Project.open(DEMO)


@functools.cache
def demo_frames(subject: str, clip: str) -> np.ndarray:
    """All frames of a demo-project clip, (N, H, W, 3) uint8, read-only."""
    from aamcore.io.video.reader import VideoReader

    with VideoReader(project().clip_path(subject, clip), cache_size=0) as r:
        out = np.stack(list(r.iter_frames()))
    out.setflags(write=False)
    return out


@dataclass
class SubjectData:
    """A demo subject's model built from its annotated frames, and those frames' parameters."""

    aam: object
    ids: list           # (clip, index) of each annotated frame
    points: np.ndarray  # (M, 68, 2)
    params: list        # FrameParams of each
    ratio_mean: float   # mean s_lower / s_upper over the annotated frames


@functools.cache
def subject(name: str) -> SubjectData:
    from aamcore.model.aam import build_aam
    from aamcore.transfer.pose import lower_ratios

    p = project()
    ids, images, points = [], [], []
    for clip in p.training_clips(name):
        fr = demo_frames(name, clip)
        for i, pts in sorted(p.annotations(name, clip).items()):
            ids.append((clip, i))
            images.append(fr[i])
            points.append(pts)
    points = np.stack(points)
    aam = build_aam(images, points)
    params = [aam.project_frame(im, pt) for im, pt in zip(images, points, strict=True)]
    return SubjectData(aam, ids, points, params, float(lower_ratios(aam, points).mean()))


def normalised_distances(points: np.ndarray) -> np.ndarray:
    """Distance vectors divided by the subject's widest-inner-mouth frame (Eq. 8)."""
    from aamcore.correspondence.expression import distance_vector

    d = distance_vector(points)
    return d / d[np.argmax(d[:, 5])]


@functools.cache
def nearest_pairs() -> tuple:
    """Pairs made without the correspondence step: every source annotated frame with the
    target annotated frame of nearest normalised distance vector.  Returns (source indices,
    target indices) into the subjects' annotated frames."""
    s, t = subject(SOURCE), subject(TARGET)
    ds, dt = normalised_distances(s.points), normalised_distances(t.points)
    dist = np.linalg.norm(ds[:, None] - dt[None], axis=2)
    return np.arange(len(ds)), dist.argmin(1)


@functools.cache
def maps(method: str) -> dict:
    """``{"u", "l", "t"}`` regressors of ``method`` on the nearest pairs (aamcore.mapping.base's
    public API; cross-validation folds grouped by target frame, as the pipeline does)."""
    from aamcore.mapping.base import make_regressor, resolve_method

    s, t = subject(SOURCE), subject(TARGET)
    si, ti = nearest_pairs()
    parts = {"u": "upper", "l": "lower", "t": "texture"}
    out = {}
    for k, part in parts.items():
        X = np.stack([getattr(s.params[i], k) for i in si])
        Y = np.stack([getattr(t.params[j], k) for j in ti])
        out[k] = make_regressor(resolve_method(method, part)).fit(X, Y, groups=np.asarray(ti))
    return out


def transfer(method: str = "sparse"):
    from aamcore.transfer.synthesis import Transfer

    s, t = subject(SOURCE), subject(TARGET)
    return Transfer(s.aam, t.aam, maps(method), s.ratio_mean, t.ratio_mean)


def scene(index: int = 0, clip: str | None = None):
    """(image, reference landmarks) of a target frame (its first training clip by default)."""
    p = project()
    clip = clip or p.training_clips(TARGET)[0]
    return demo_frames(TARGET, clip)[index], p.reference_landmarks(TARGET, clip)[index]
