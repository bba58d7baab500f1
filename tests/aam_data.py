"""The demo protocol of the AAM tests and benchmarks: training frames, held-out frames, models.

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
# names the AAM tests and benchmarks/fit_speed.py use.
landmarks = reference
__all__ = ["SUBJECTS", "frames", "landmarks", "training_set", "held_out", "model", "perturb"]


def available() -> bool:
    """Kept only for ``benchmarks/fit_speed.py`` (it checks before running); tests never call it.

    The demo data is part of the repository, so this is true in any complete checkout.
    Remove it once the benchmarks have their own data helpers (issue 12).
    """
    from repo_data import DEMO

    return (DEMO / "project.json").is_file()


SKIP_REASON = "the bundled demo project projects/demo is missing (benchmarks/fit_speed.py only)"


def training_set(speaker: str):
    """(images, shapes, ids) of a subject's training frames under the demo protocol."""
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

    Returns a list of ``(clip, frame_indices)``.
    """
    clips, idx, unseen = SUBJECTS[speaker]
    out = []
    for c in clips:
        n = len(landmarks(speaker, c))
        out.append((c, [i for i in range(n) if i not in set(idx)]))
    for c in unseen:
        out.append((c, list(range(len(landmarks(speaker, c))))))
    return out


@functools.lru_cache(maxsize=None)
def model(speaker: str):
    """The subject's AAM built from its training frames (cached per process)."""
    from aamcore.model import build_aam

    images, shapes, _ = training_set(speaker)
    return build_aam(images, shapes)


def perturb(points: np.ndarray, rng: np.random.Generator, scale=0.04, angle_deg=4.0, shift=0.05):
    """The reference shape under a random similarity: the brief's perturbed start.

    Scale by ``1 + U(-scale, scale)``, rotate by ``U(-angle, angle)`` degrees about the
    centroid and translate by ``U(-shift, shift)`` times the face size (the larger side of
    the shape's bounding box) in x and y.
    """
    c = points.mean(0)
    size = np.ptp(points, axis=0).max()
    s = 1 + rng.uniform(-scale, scale)
    a = np.deg2rad(rng.uniform(-angle_deg, angle_deg))
    t = rng.uniform(-shift, shift, 2) * size
    r = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
    return (points - c) @ r.T * s + c + t
