"""What each workflow step needs, and whether the project has it (Qt-free).

Issue 14: the order of work was hidden; the rules for a model appeared only as
failures, one at a time.  :func:`project_status` reads the project's files once
(annotations, model, tracks with their lost frames, pairs, mappings) and the
``*_blocker`` functions say, in GUI terms, what is missing before an action can
work: the text the steps show as a disabled button's tooltip and in their
"needs" panel.  No fitting happens here: only files are read, and the one
shape check is the library's own (``build_shape_model``).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from aamcore.errors import AamError
from aamcore.markup import IBUG68
from aamcore.model.aam import MIN_FRAMES
from aamcore.model.shape import build_shape_model

#: Fewest accepted pairs ``train`` accepts (the library's rule: at least 3).
MIN_PAIRS = 3
#: The action names as the GUI shows them (one name for one idea in every message).
BUILD = "Build models and track clips"
TRAIN = "Train and evaluate"
AUTO = "Choose N automatically"
COMPUTE = "Compute SSIM"


@dataclass
class ClipStatus:
    """One clip: annotations, track and lost frames, whether its video is there."""

    subject: str
    clip: str
    n_frames: int
    annotated: int
    tracked: bool = False
    lost: int = 0  # frames the tracker lost (0 when untracked)
    missing: bool = False  # the video file is not where the project says
    changed: bool = False  # the video file is there but is not the one the clip was added with
    stale: bool = False  # tracked before the model or the clip's annotations last changed


@dataclass
class SubjectStatus:
    """One subject: what its model needs and whether its clips are tracked."""

    name: str
    role: str
    annotated: int
    varied_upper: bool
    varied_lower: bool
    model: bool
    model_stale: bool  # annotations changed after the model was built
    clips: list = field(default_factory=list)

    @property
    def enough_frames(self) -> bool:
        return self.annotated >= MIN_FRAMES

    @property
    def varied(self) -> bool:
        return self.varied_upper and self.varied_lower

    @property
    def tracked(self) -> int:
        return sum(c.tracked for c in self.clips)

    @property
    def lost(self) -> int:
        return sum(c.lost for c in self.clips if c.tracked)

    @property
    def all_tracked(self) -> bool:
        return all(c.tracked and not c.stale for c in self.clips if not (c.missing or c.changed))

    def untracked_reason(self) -> str:
        """Why this subject's frames do not all have landmarks from its current model (GUI terms)."""
        if not self.model:
            return "no model yet, so no landmarks on its frames"
        clips = [c for c in self.clips if not (c.missing or c.changed)]
        untracked = [c.clip for c in clips if not c.tracked]
        stale = [c.clip for c in clips if c.tracked and c.stale]
        if untracked:
            return f"{', '.join(untracked)} not tracked yet"
        if stale:
            return f"annotations changed since {', '.join(stale)} {'was' if len(stale) == 1 else 'were'} tracked"
        return "not every frame has landmarks yet"

    def build_blocker(self) -> str | None:
        """Why this subject's model cannot be built yet (GUI terms), or None."""
        if not self.enough_frames:
            return (f"{self.name}: {self.annotated} of {MIN_FRAMES} annotated frames needed: annotate "
                    f"{MIN_FRAMES - self.annotated} more in the Landmarks step (S suggests the points)")
        if not self.varied:
            part = " and ".join(p for p, ok in (("upper", self.varied_upper), ("lower", self.varied_lower))
                                if not ok)
            return (f"{self.name}: the annotated frames do not vary in the {part} face: annotate frames "
                    "with other expressions (open and closed mouth, raised brows) in the Landmarks step")
        return None

    def lines(self) -> list:
        """``(ok, text)`` lines for the needs panel."""
        frames = "frame" if self.annotated == 1 else "frames"
        out = [(self.enough_frames, f"{self.annotated} annotated {frames} (need {MIN_FRAMES})"),
               (self.varied, "varied in both face parts" if self.varied else
                "not varied in the " + " and ".join(p for p, ok in (("upper", self.varied_upper),
                                                                    ("lower", self.varied_lower)) if not ok)
                + " face")]
        out.append((self.model and not self.model_stale,
                    "model built" + (" (annotations changed since: rebuild)" if self.model_stale else "")
                    if self.model else "no model yet"))
        n = len(self.clips)
        lost = f", {self.lost} lost frame{'' if self.lost == 1 else 's'}" if self.lost else ""
        stale = " (annotations changed since: track again)" if any(c.stale for c in self.clips if c.tracked) else ""
        out.append((self.all_tracked and not self.lost, f"{self.tracked}/{n} clips tracked{lost}{stale}"))
        missing = [c.clip for c in self.clips if c.missing]
        if missing:
            out.append((False, f"video missing: {', '.join(missing)} (right-click the clip: Locate file...)"))
        changed = [c.clip for c in self.clips if c.changed]
        if changed:
            out.append((False, f"video changed: {', '.join(changed)} (right-click the clip: Locate file...)"))
        return out


@dataclass
class ProjectStatus:
    source: SubjectStatus
    target: SubjectStatus
    pairs: int
    mappings: list
    references: dict
    #: Trained methods whose mapping was trained on other pairs or models than now.
    stale_mappings: list = field(default_factory=list)

    @property
    def subjects(self) -> tuple:
        return (self.source, self.target)

    def clip(self, subject: str, clip: str) -> ClipStatus | None:
        for s in self.subjects:
            if s.name == subject:
                for c in s.clips:
                    if c.clip == clip:
                        return c
        return None


def _varied(shapes: np.ndarray) -> tuple:
    """Whether the upper and the lower face shapes vary beyond a similarity (``build_aam``'s test)."""
    if len(shapes) < 2:
        return False, False
    size2 = float((shapes.mean(axis=0) ** 2).sum())
    out = []
    for part in (IBUG68.upper, IBUG68.lower):
        try:
            sm = build_shape_model(shapes[:, part], 0.95)
        except AamError:
            out.append(False)
            continue
        out.append(bool(sm.n_modes > 0 and sm.eigenvalues.sum() > 1e-12 * size2))
    return out[0], out[1]


#: Most annotated frames read for the variation test.
SAMPLE = 24


def _newest(project, subject: str, clip: str) -> float | None:
    """Modification time of a clip's newest annotation file (one directory listing)."""
    import os

    folder = project.annotation_path(subject, clip, 0).parent
    try:
        return max((e.stat().st_mtime for e in os.scandir(folder) if e.is_file()), default=None)
    except OSError:
        return None


def _mtime(path) -> float | None:
    try:
        return path.stat().st_mtime
    except OSError:
        return None


def _model_stale(project, subject: str, model_t: float, newest_ann: dict) -> bool:
    """The model was built from other annotations than the subject's current ones.

    By content when the model has its inputs record (:func:`aamcore.project.store.model_inputs`),
    so a copied project is judged right; by modification times for a model built before
    the records existed.
    """
    from aamcore.project.store import model_inputs, recorded_inputs

    recorded = recorded_inputs(project.model_path(subject))
    if recorded is not None:
        return recorded != model_inputs(project, subject)
    newest = max([t for t in newest_ann.values() if t is not None], default=None)
    return newest is not None and newest > model_t


def _track_stale(project, subject: str, clip: str, model_t, ann_t) -> bool:
    """The track was made with another model or other annotations of its clip than today's."""
    from aamcore.project.store import recorded_inputs, track_inputs

    path = project.track_path(subject, clip)
    recorded = recorded_inputs(path)
    if recorded is not None:
        if model_t is None:
            return False  # no model to compare with: nothing to rebuild the track from
        try:
            return recorded != track_inputs(project, subject, clip)
        except OSError:
            return True
    tt = _mtime(path)
    if tt is None:
        return False
    return (model_t is not None and model_t > tt) or (ann_t is not None and ann_t > tt)


def video_changed(project, subject: str, clip: str) -> bool:
    """Whether a clip's video file, which is there, is not the one it was added with
    (another checksum, or unreadable).  Hashed once per file state
    (:mod:`aamcore.project.integrity`): after the first call, one ``stat``."""
    try:
        return not project.check_clip(subject, clip)
    except AamError:
        return True  # there but unreadable


def subject_status(project, subject: str, track_of=None) -> SubjectStatus:
    """Read one subject's state from the project's files.

    Parameters
    ----------
    track_of : callable, optional
        ``track_of(subject, clip) -> Track | None`` (the editor's cached store);
        default: read the track file.
    """
    if track_of is None:
        from aamcore.project.store import load_track

        def track_of(s, c):
            return load_track(project, s, c) if project.track_path(s, c).exists() else None

    ids, newest_ann = [], {}
    clips = []
    for c in project.clip_names(subject):
        idx = project.annotated_indices(subject, c)
        ids += [(c, i) for i in idx]
        newest_ann[c] = _newest(project, subject, c) if idx else None
        info = project.clip(subject, c)
        missing = not project.clip_path(subject, c).exists()
        changed = not missing and video_changed(project, subject, c)
        cs = ClipStatus(subject, c, int(info.n_frames), len(idx), missing=missing, changed=changed)
        try:
            t = track_of(subject, c)
        except AamError:
            t = None  # a broken track file counts as untracked: tracking again replaces it
        if t is not None:
            cs.tracked = True
            cs.lost = int(np.count_nonzero(np.asarray(t.lost)))
        clips.append(cs)
    # The variation test on at most SAMPLE frames spread over the list: shapes that vary
    # there vary in the whole set, and reading every .pts file would cost a second.
    pick = ids if len(ids) <= SAMPLE else [ids[k] for k in np.linspace(0, len(ids) - 1, SAMPLE).astype(int)]
    shapes = [project.annotation(subject, c, i) for c, i in pick]
    arr = np.asarray(shapes, dtype=float).reshape(-1, 68, 2)
    up, lo = _varied(arr)
    model_path = project.model_path(subject)
    model_t = _mtime(model_path)
    model_stale = model_t is not None and _model_stale(project, subject, model_t, newest_ann)
    for cs in clips:
        if cs.tracked:
            cs.stale = _track_stale(project, subject, cs.clip, model_t, newest_ann.get(cs.clip))
    return SubjectStatus(subject, project.subject(subject).role, len(ids), up, lo,
                         model_t is not None, model_stale, clips)


def project_status(project, track_of=None) -> ProjectStatus:
    """Everything the steps' needs panels show, read from the project's files."""
    from aamcore.project.store import load_pairs, mapping_stale
    from aamcore.steps.mappings import trained_methods

    try:
        pairs = len(load_pairs(project))
    except AamError:
        pairs = 0
    try:
        mappings = list(trained_methods(project))
    except AamError:
        mappings = []
    try:
        stale = [m for m in mappings if mapping_stale(project, m)]
    except OSError:  # a model or the pairs unreadable: said by the steps that read them
        stale = []
    refs = {s: project.reference_frame(s) for s in (project.source, project.target)}
    return ProjectStatus(subject_status(project, project.source, track_of),
                         subject_status(project, project.target, track_of), pairs, mappings, refs, stale)


# ------------------------------------------------------------------ blockers, in GUI terms
def build_blocker(status: ProjectStatus) -> str | None:
    """Why "Build models and track clips" cannot run yet, or None."""
    reasons = [r for r in (s.build_blocker() for s in status.subjects) if r]
    return "; ".join(reasons) or None


def landmarks_blocker(status: ProjectStatus) -> str | None:
    """Why the steps that need landmarks on every frame (Reference, Correspondences) cannot work yet."""
    b = build_blocker(status)
    if b:
        return b
    todo = [f"{s.name}: {s.untracked_reason()}" for s in status.subjects if not (s.model and s.all_tracked)]
    if todo:
        return f"{'; '.join(todo)}: use {BUILD} (Reference step)"
    return None


def pairs_blocker(status: ProjectStatus) -> str | None:
    return landmarks_blocker(status)


def train_blocker(status: ProjectStatus) -> str | None:
    """Why "Train and evaluate" cannot run yet, or None."""
    no_model = [s.name for s in status.subjects if not s.model]
    if no_model:
        b = build_blocker(status)
        return b or f"{' and '.join(no_model)}: no model yet: use {BUILD} (Reference step)"
    if status.pairs < MIN_PAIRS:
        return (f"{status.pairs} accepted pairs; at least {MIN_PAIRS} are needed: accept pairs in the "
                f"Correspondences step (or {AUTO})")
    return None


def preview_blocker(status: ProjectStatus, clip: str | None = None, scene: str | None = None) -> str | None:
    """Why a preview / export of ``clip`` onto ``scene`` cannot work yet, or None."""
    if not status.mappings:
        b = train_blocker(status)
        return b or f"no trained mapping yet: use {TRAIN} in the Train step"
    for subject, name in ((status.source, clip), (status.target, scene)):
        if name is None:
            continue
        c = status.clip(subject.name, name)
        if c is None:
            continue
        if c.missing:
            return f"{subject.name}/{name}: the video file is missing: right-click it in the clip list, Locate file..."
        if c.changed:
            return (f"{subject.name}/{name}: the video file changed since the clip was added: right-click it in "
                    "the clip list, Locate file...")
        if not c.tracked:
            return f"{subject.name}/{name} is not tracked yet: use {BUILD} (Reference step)"
        if c.lost >= c.n_frames:
            return (f"{subject.name}/{name}: the tracker lost the face on every frame: annotate a few frames "
                    f"of that clip in the Landmarks step, then {BUILD} again")
    return None


def lost_note(status: ProjectStatus, subject: str, clip: str) -> str:
    """A line about a clip's lost frames, naming what to do; empty when none are lost."""
    c = status.clip(subject, clip)
    if c is None or not c.tracked or not c.lost:
        return ""
    return (f"{subject}/{clip}: {c.lost} of {c.n_frames} frames lost by the tracker (red in the frame strip): "
            f"annotate a few of them in the Landmarks step, then {BUILD} again")
