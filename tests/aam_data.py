"""The demo protocol of the AAM tests: training frames, held-out frames, models.

Frames and reference landmarks come from the bundled demo project through
``tests/repo_data.py`` (the one data locator), read directly (PyAV, ``.npz``), so the
AAM tests do not depend on the project module.  Results are cached per process: the
same clips are decoded and the same models built once however many tests use them.
"""

from __future__ import annotations

import functools

import demo_protocol
from demo_protocol import S1_TRAIN_FRAMES, SUBJECTS, perturb
from repo_data import frames, reference

# ``frames(speaker, clip)`` and ``landmarks(speaker, clip)`` are the locator's, under the
# names the AAM tests use; the protocol (SUBJECTS, S1_TRAIN_FRAMES, the perturbed start) is demo_protocol's.
landmarks = reference
__all__ = ["SUBJECTS", "S1_TRAIN_FRAMES", "frames", "landmarks", "training_set", "held_out", "model", "perturb"]


def training_set(speaker: str):
    """A subject's training frames under the demo protocol (:func:`demo_protocol.training_set`)."""
    return demo_protocol.training_set(speaker, frames, landmarks)


def held_out(speaker: str):
    """Evaluation frames: every non-training frame of the training clips + all unseen clips."""
    return demo_protocol.held_out(speaker, landmarks)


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
