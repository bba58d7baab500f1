"""Demo-project data for the transfer, dynamics and render tests.

Everything is built from the bundled demo project (found by ``tests/repo_data.py``)
through the project API, by ``demo_protocol`` (shared with the benchmarks): each subject's
AAM from its annotated frames, every annotated frame's parameters (``AAM.project_frame``),
and correspondence pairs made without the correspondence module: each source training
frame is paired with the target training frame whose normalised distance vector (METHOD
§4, Eq. 8, each subject divided by its own widest-mouth frame) is nearest.  Results are
cached per process.
"""

from __future__ import annotations

import functools

import numpy as np

import demo_protocol
import repo_data
from aamcore.mapping.base import PARTS
from aamcore.steps.mappings import PairData, fit_mapping
from demo_protocol import SOURCE, TARGET, UNSEEN, SubjectData, nearest_pairs, subject_data, subject_transfer


@functools.cache
def project():
    """The bundled demo project, opened once (read-only: nothing here changes it)."""
    from aamcore.project.project import Project

    return Project.open(repo_data.demo_project())


def clip_frames(subject: str, clip: str) -> np.ndarray:
    """All frames of a demo clip, (N, H, W, 3) uint8 (read-only, decoded once per process)."""
    return repo_data.frames(subject, clip)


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
    return subject_data(project(), name, clip_frames)


@functools.cache
def pairs() -> tuple:
    """(source indices, target indices) into the subjects' annotated frames: nearest d̄."""
    return nearest_pairs(subject(SOURCE).points, subject(TARGET).points)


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
    return subject_transfer(subject(SOURCE), subject(TARGET), maps(method))


def scene(index: int = 0, clip: str | None = None):
    """(image, landmarks) of a target frame (first training clip by default)."""
    return demo_protocol.scene(project(), clip_frames, index, clip)


def source_clip(clip: str = UNSEEN):
    """(frames, reference landmarks) of a source clip."""
    return clip_frames(SOURCE, clip), project().reference_landmarks(SOURCE, clip)


@functools.cache
def unseen() -> tuple:
    """(frames, reference landmarks, FrameParams of each frame) of the unseen source clip,
    under the source's model (cached for the session: do not change them)."""
    from aamcore.transfer.synthesis import FrameProjector

    frames, pts = source_clip(UNSEEN)
    project = FrameProjector(subject(SOURCE).aam)
    return frames, pts, [project(f, p) for f, p in zip(frames, pts, strict=True)]
