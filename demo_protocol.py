"""The demo protocol and the data derived from it, shared by the tests and the benchmarks.

Neither of those imports the other (``tests/`` reads what the repository ships,
``benchmarks/`` also the shared GRID data), and both evaluate on the same protocol, so the
derivations live here once and each side passes its own data source: functions
``frames(speaker, clip)`` and ``landmarks(speaker, clip)`` returning a clip's frames
``(N, H, W, 3)`` and reference landmarks ``(N, 68, 2)``.  Only the tests and the
benchmarks import this module (``pytest`` and the benchmarks put the repository root on
``sys.path``); the installed library does not contain it.

The protocol (``SUBJECTS``): s1's model from frames 0, 5, ..., 70 of pripzn swwv9a lgbs8p
bbaz5s swwj1a swiu6p (90 frames), s23's from frames 0, 2, ..., 74 of priazn lrwp9a (76
frames); the s1 clips bbaf2n and lrbr4n are unseen.  On a project (the bundled demo),
:func:`subject_data` builds a subject's model from its annotated frames and
:func:`nearest_pairs` pairs the two subjects' annotated frames without the correspondence
step.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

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
#: The transfer direction of the demo, and its unseen source clip.
SOURCE, TARGET, UNSEEN = "s1", "s23", "bbaf2n"


# --------------------------------------------------------------------------- fitting protocol
def training_set(speaker: str, frames, landmarks):
    """A subject's training frames under the demo protocol.

    Parameters
    ----------
    speaker : str
        ``"s1"`` or ``"s23"``.
    frames, landmarks : callable
        ``(speaker, clip) -> (N, H, W, 3)`` frames and ``(N, 68, 2)`` reference landmarks.

    Returns
    -------
    images : list of (H, W, 3) uint8 ndarray
    shapes : (M, 68, 2) float64 ndarray
        Their reference landmarks.
    ids : list of (clip, index)
    """
    clips, idx, _ = SUBJECTS[speaker]
    images, shapes, ids = [], [], []
    for c in clips:
        fr, lm = frames(speaker, c), landmarks(speaker, c)
        for i in idx:
            images.append(fr[i])
            shapes.append(lm[i])
            ids.append((c, i))
    return images, np.stack(shapes), ids


def held_out(speaker: str, landmarks):
    """Evaluation frames: every non-training frame of the training clips, then all unseen clips.

    Parameters
    ----------
    speaker : str
    landmarks : callable
        ``(speaker, clip) -> (N, 68, 2)``: only its length is used.

    Returns
    -------
    list of (clip, list of int)
    """
    clips, idx, unseen = SUBJECTS[speaker]
    train = set(idx)
    out = [(c, [i for i in range(len(landmarks(speaker, c))) if i not in train]) for c in clips]
    out += [(c, list(range(len(landmarks(speaker, c))))) for c in unseen]
    return out


def perturb(points: np.ndarray, rng: np.random.Generator, scale=0.04, angle_deg=4.0, shift=0.05):
    """The reference shape under a random similarity: the perturbed start of the fitting tests.

    Scale by ``1 + U(-scale, scale)``, rotate by ``U(-angle, angle)`` degrees about the
    centroid and translate by ``U(-shift, shift)`` times the face size (the larger side of
    the shape's bounding box) in x and y.  Draw order: scale, angle, translation (the order
    fit_speed's published runs used).

    Parameters
    ----------
    points : (68, 2) ndarray
    rng : numpy.random.Generator
        Seeded by the caller, so every run draws the same start.
    scale, angle_deg, shift : float
        Bounds of the uniform draws.

    Returns
    -------
    (68, 2) ndarray
        A new array.
    """
    c = points.mean(0)
    size = np.ptp(points, axis=0).max()
    s = 1 + rng.uniform(-scale, scale)
    a = np.deg2rad(rng.uniform(-angle_deg, angle_deg))
    t = rng.uniform(-shift, shift, 2) * size
    r = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
    return (points - c) @ r.T * s + c + t


# --------------------------------------------------------------------------- a project's subjects
@dataclass
class SubjectData:
    """A subject's model built from its annotated frames, and those frames' parameters."""

    aam: object
    ids: list           # (clip, index) of each annotated frame
    points: np.ndarray  # (M, 68, 2), read-only
    params: list        # FrameParams of each
    ratio_mean: float   # mean s_lower / s_upper over the annotated frames


def subject_data(project, name: str, frames) -> SubjectData:
    """A subject's AAM built (with the default options) from a project's annotated frames.

    Parameters
    ----------
    project : aamcore.project.project.Project
    name : str
        The subject.
    frames : callable
        ``(subject, clip) -> (N, H, W, 3)`` frames of the project's clip.

    Returns
    -------
    SubjectData
        The points are read-only: callers cache the result and share it.
    """
    from aamcore.model.aam import build_aam
    from aamcore.transfer.pose import lower_ratios

    ids, images, points = [], [], []
    for clip in project.training_clips(name):
        fr = frames(name, clip)
        for i, pts in sorted(project.annotations(name, clip).items()):
            ids.append((clip, i))
            images.append(fr[i])
            points.append(pts)
    points = np.stack(points)
    points.setflags(write=False)
    aam = build_aam(images, points)
    params = [aam.project_frame(im, pt) for im, pt in zip(images, points, strict=True)]
    return SubjectData(aam, ids, points, params, float(lower_ratios(aam, points).mean()))


def normalised_distances(points: np.ndarray) -> np.ndarray:
    """Distance vectors divided by the subject's widest-inner-mouth frame (METHOD §4, Eq. 8)."""
    from aamcore.correspondence.expression import distance_vector

    d = distance_vector(points)
    return d / d[np.argmax(d[:, 5])]


def nearest_pairs(source_points: np.ndarray, target_points: np.ndarray) -> tuple:
    """Pairs made without the correspondence step: every source frame with the target frame
    of nearest normalised distance vector.

    Returns
    -------
    (source indices, target indices) : two read-only (M,) int arrays
    """
    ds, dt = normalised_distances(source_points), normalised_distances(target_points)
    dist = np.linalg.norm(ds[:, None] - dt[None], axis=2)
    si, ti = np.arange(len(ds)), dist.argmin(1)
    si.setflags(write=False)
    ti.setflags(write=False)
    return si, ti


def subject_transfer(source: SubjectData, target: SubjectData, maps: dict):
    """A :class:`aamcore.transfer.synthesis.Transfer` between two subjects' models with ``maps``
    (``{"u", "l", "t"}`` regressors), at the subjects' mean lower-face ratios."""
    from aamcore.transfer.synthesis import Transfer

    return Transfer(source.aam, target.aam, maps, source.ratio_mean, target.ratio_mean)


def scene(project, frames, index: int = 0, clip: str | None = None):
    """(image, reference landmarks) of a target frame (its first training clip by default).

    ``frames`` is ``(subject, clip) -> (N, H, W, 3)``, as for :func:`subject_data`.
    """
    clip = clip or project.training_clips(TARGET)[0]
    return frames(TARGET, clip)[index], project.reference_landmarks(TARGET, clip)[index]
