"""Demo-project data for the transfer, dynamics and render tests.

Everything is built from the bundled demo project (found by ``tests/repo_data.py``)
through the project API: each subject's AAM from its annotated frames, every annotated frame's
parameters (``AAM.project_frame``), and correspondence pairs made here without the
correspondence module: each source training frame is paired with the target training
frame whose normalised distance vector (METHOD §4, Eq. 8, each subject divided by its own
widest-mouth frame) is nearest.  Results are cached per process.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

import repo_data
from aamcore.mapping.base import PARTS
from aamcore.steps.mappings import PairData, fit_mapping

SOURCE, TARGET = "s1", "s23"
UNSEEN = "bbaf2n"


@functools.cache
def project():
    """The bundled demo project, opened once (read-only: nothing here changes it)."""
    from aamcore.project.project import Project

    return Project.open(repo_data.demo_project())


def clip_frames(subject: str, clip: str) -> np.ndarray:
    """All frames of a demo clip, (N, H, W, 3) uint8 (read-only, decoded once per process)."""
    return repo_data.frames(subject, clip)


@dataclass
class SubjectData:
    """A subject's model and annotated frames."""

    aam: object
    ids: list          # (clip, index) of each annotated frame
    points: np.ndarray  # (M, 68, 2)
    params: list       # FrameParams of each
    ratio_mean: float  # mean s_lower / s_upper over the annotated frames


@functools.cache
def subject(name: str) -> SubjectData:
    """A subject's AAM built from the demo's annotated frames, with their parameters.

    Parameters
    ----------
    name : str
        ``SOURCE`` or ``TARGET``.

    Returns
    -------
    SubjectData
        Cached for the session (shared by every test: do not change it).
    """
    from aamcore.model.aam import build_aam
    from aamcore.transfer.pose import lower_ratios

    p = project()
    ids, images, points = [], [], []
    for clip in p.training_clips(name):
        frames = clip_frames(name, clip)
        for i, pts in sorted(p.annotations(name, clip).items()):
            ids.append((clip, i))
            images.append(frames[i])
            points.append(pts)
    points = np.stack(points)
    points.setflags(write=False)  # cached for the session: no test may change it for the others
    aam = build_aam(images, points)
    params = [aam.project_frame(im, pt) for im, pt in zip(images, points, strict=True)]
    return SubjectData(aam, ids, points, params, float(lower_ratios(aam, points).mean()))


def normalised_distances(points: np.ndarray) -> np.ndarray:
    """Distance vectors divided by the subject's widest-inner-mouth frame (Eq. 8)."""
    from aamcore.correspondence.expression import distance_vector

    d = distance_vector(points)
    return d / d[np.argmax(d[:, 5])]


@functools.cache
def pairs() -> tuple:
    """(source indices, target indices) into the subjects' annotated frames: nearest d̄."""
    s, t = subject(SOURCE), subject(TARGET)
    ds, dt = normalised_distances(s.points), normalised_distances(t.points)
    dist = np.linalg.norm(ds[:, None] - dt[None], axis=2)
    si, ti = np.arange(len(ds)), dist.argmin(1)
    si.setflags(write=False)
    ti.setflags(write=False)
    return si, ti


@functools.cache
def maps(method: str) -> dict:
    """The three regressors of ``method`` fitted on :func:`pairs` (cached for the session).

    Groups are the target frames, so pairs sharing a target frame stay in one fold.
    """
    s, t = subject(SOURCE), subject(TARGET)
    si, ti = pairs()
    fields = {part: key for part, key in PARTS.items()}
    data = PairData(
        source_ids=[("source", int(i)) for i in si], target_ids=[("target", int(j)) for j in ti],
        source={k: np.stack([getattr(s.params[i], k) for i in si]) for k in fields.values()},
        target={k: np.stack([getattr(t.params[j], k) for j in ti]) for k in fields.values()},
    )
    return {PARTS[part]: reg for part, reg in fit_mapping(method, data).items()}


@functools.cache
def transfer(method: str = "sparse"):
    """A :class:`aamcore.transfer.synthesis.Transfer` s1 -> s23 with :func:`maps` (cached for the session)."""
    from aamcore.transfer.synthesis import Transfer

    s, t = subject(SOURCE), subject(TARGET)
    return Transfer(s.aam, t.aam, maps(method), s.ratio_mean, t.ratio_mean)


def scene(index: int = 0, clip: str | None = None):
    """(image, landmarks) of a target frame (first training clip by default)."""
    p = project()
    clip = clip or p.training_clips(TARGET)[0]
    return clip_frames(TARGET, clip)[index], p.reference_landmarks(TARGET, clip)[index]


def source_clip(clip: str = UNSEEN):
    """(frames, reference landmarks) of a source clip."""
    return clip_frames(SOURCE, clip), project().reference_landmarks(SOURCE, clip)
