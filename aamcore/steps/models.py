"""Building each subject's AAM from its annotations (METHOD §2)."""

from __future__ import annotations

import numpy as np

from aamcore.errors import ModelError
from aamcore.io.video.reader import VideoReader
from aamcore.model.aam import build_aam
from aamcore.progress import report
from aamcore.project.store import model_inputs, record_inputs


def _subjects(project, name=None) -> list:
    """The named subject, or every subject (source first)."""
    if name is not None:
        project.subject(name)
        return [name]
    return [project.source, project.target]


def annotated_images(project, subject, progress=None):
    """Decode every annotated frame of a subject.

    Returns
    -------
    frame_ids : list of (clip, index)
    images : list of (H, W, 3) uint8 RGB
    shapes : (N, 68, 2) ndarray
    """
    ids = project.annotated_frames(subject)
    images, shapes = [], []
    for clip in project.training_clips(subject):
        marks = project.annotations(subject, clip)
        with VideoReader(project.clip_path(subject, clip)) as reader:
            for i in sorted(marks):
                images.append(reader[i])
                shapes.append(marks[i])
                report(progress, len(images), len(ids))
    return ids, images, np.asarray(shapes, dtype=float).reshape(-1, 68, 2)


def build_subject(project, subject, progress=None, features=None):
    """Build and save a subject's AAM from its annotations.

    ``features``: what the fitters run on (``model.FIT_FEATURES``; project setting
    ``fit_features``, default "grey").

    Returns
    -------
    AAM
    """
    # Annotations were placed on the videos as they were: a changed training clip is refused.
    project.require_fresh([project.clip_path(subject, c) for c in project.training_clips(subject)],
                          f"building {subject}")
    # Read before the frames, so an edit made while building shows the model as out of date.
    inputs = model_inputs(project, subject)
    ids, images, shapes = annotated_images(project, subject, progress)
    if not ids:
        raise ModelError(f"{project.root}: subject {subject!r} has no annotated frame; annotate some first")
    s = project.settings
    try:
        aam = build_aam(
            images, shapes,
            shape_variance=s["shape_variance"], texture_variance=s["texture_variance"],
            n_scales=s["n_scales"], reference_pixels=s["reference_pixels"],
            fit_features=features or s.get("fit_features", "grey"),
        )
    except ModelError as e:
        raise ModelError(f"subject {subject!r}: {e}") from None
    aam.save(project.model_path(subject))
    record_inputs(project.model_path(subject), inputs)
    return aam
