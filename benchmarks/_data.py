"""The benchmarks' own data helpers (nothing here comes from ``tests/``).

Two kinds of data:

- **Shared data** (``../shared/data`` beside the repository, or ``$AAM_SHARED_DATA``): the
  GRID clips and the dlib reference landmarks of every frame (see that folder's README).
  Benchmarks may use it; the test suite does not.
- **The bundled demo project** (``projects/demo``): the same GRID clips, the annotations a
  user would have made (every 5th frame of s1's six training clips, every 2nd of s23's two)
  and the reference landmarks.

The demo protocol (``SUBJECTS``, the perturbed start) and the data derived from it are
``demo_protocol``'s (at the repository root, shared with the tests): here each is applied
to the benchmarks' data sources.

Importing this module needs only numpy; PyAV and ``aamcore`` are imported when used.
Everything is cached per process.
"""

from __future__ import annotations

import functools
import json
import os
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
# The protocol and its derivations are shared with the tests (demo_protocol at the root).
sys.path.insert(0, str(ROOT))

import demo_protocol  # noqa: E402

# The names the benchmarks read as D.<name> (import _data as D), the protocol's own.
from demo_protocol import (  # noqa: E402, F401
    S1_TRAIN_CLIPS,
    S1_UNSEEN_CLIPS,
    S23_TRAIN_CLIPS,
    SOURCE,
    SUBJECTS,
    TARGET,
    UNSEEN,
    SubjectData,
    perturb,
    subject_data,
    subject_transfer,
)

SHARED_DATA = Path(os.environ.get("AAM_SHARED_DATA", ROOT.parent / "shared" / "data"))
DEMO = ROOT / "projects" / "demo"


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
    return demo_protocol.training_set(speaker, frames, landmarks)


def held_out(speaker: str):
    """Evaluation frames: the non-training frames of the training clips, then every frame
    of the unseen clips; a list of ``(clip, frame indices)``."""
    return demo_protocol.held_out(speaker, landmarks)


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


@functools.cache
def subject(name: str) -> SubjectData:
    """A demo subject's model built from its annotated frames, and those frames' parameters."""
    return subject_data(project(), name, demo_frames)


@functools.cache
def nearest_pairs() -> tuple:
    """Pairs made without the correspondence step: every source annotated frame with the
    target annotated frame of nearest normalised distance vector.  Returns (source indices,
    target indices) into the subjects' annotated frames."""
    return demo_protocol.nearest_pairs(subject(SOURCE).points, subject(TARGET).points)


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
    """The s1 -> s23 transfer with :func:`maps` of ``method``."""
    return subject_transfer(subject(SOURCE), subject(TARGET), maps(method))


def scene(index: int = 0, clip: str | None = None):
    """(image, reference landmarks) of a target frame (its first training clip by default)."""
    return demo_protocol.scene(project(), demo_frames, index, clip)
