"""The demo protocol of the AAM tests: training frames, held-out frames, models.

Frames and reference landmarks come from the bundled demo project through
``tests/repo_data.py`` (the one data locator), read directly (PyAV, ``.npz``), so the
AAM tests do not depend on the project module.  Results are cached per process: the
same clips are decoded and the same models built once however many tests use them.
"""

from __future__ import annotations

import functools

import numpy as np

from repo_data import frames, reference

#: Training clips and frames of the demo models (the brief's protocol).
S1_TRAIN_CLIPS = ("pripzn", "swwv9a", "lgbs8p", "bbaz5s", "swwj1a", "swiu6p")
S1_TRAIN_FRAMES = tuple(range(0, 75, 5))
S1_UNSEEN_CLIPS = ("bbaf2n", "lrbr4n")
S23_TRAIN_CLIPS = ("priazn", "lrwp9a")
S23_TRAIN_FRAMES = tuple(range(0, 75, 2))

SUBJECTS = {
    "s1": (S1_TRAIN_CLIPS, S1_TRAIN_FRAMES, S1_UNSEEN_CLIPS),
    "s23": (S23_TRAIN_CLIPS, S23_TRAIN_FRAMES, ()),
}


# ``frames(speaker, clip)`` and ``landmarks(speaker, clip)`` are the locator's, under the
# names the AAM tests use.
landmarks = reference
__all__ = ["SUBJECTS", "frames", "landmarks", "training_set", "held_out", "model", "perturb"]


def training_set(speaker: str):
    """A subject's training frames under the demo protocol.

    Parameters
    ----------
    speaker : str
        ``"s1"`` or ``"s23"``.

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


def held_out(speaker: str):
    """Evaluation frames: every non-training frame of the training clips + all unseen clips.

    Parameters
    ----------
    speaker : str

    Returns
    -------
    list of (clip, list of int)
    """
    clips, idx, unseen = SUBJECTS[speaker]
    out = []
    for c in clips:
        n = len(landmarks(speaker, c))
        out.append((c, [i for i in range(n) if i not in set(idx)]))
    for c in unseen:
        out.append((c, list(range(len(landmarks(speaker, c))))))
    return out


@functools.cache
def model(speaker: str):
    """The subject's AAM built from :func:`training_set` (cached per process: do not change it).

    Returns
    -------
    aamcore.model.aam.AAM
    """
    from aamcore.model.aam import build_aam

    images, shapes, _ = training_set(speaker)
    return build_aam(images, shapes)


def perturb(points: np.ndarray, rng: np.random.Generator, scale=0.04, angle_deg=4.0, shift=0.05):
    """The reference shape under a random similarity: the brief's perturbed start.

    Scale by ``1 + U(-scale, scale)``, rotate by ``U(-angle, angle)`` degrees about the
    centroid and translate by ``U(-shift, shift)`` times the face size (the larger side of
    the shape's bounding box) in x and y.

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
