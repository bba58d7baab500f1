"""The GUI's long actions as plain functions of a project (Qt-free, testable without a window).

The window runs them on a worker with progress in the status bar; tests call them
directly.  Each is a sequence of ``aamcore.steps`` calls: no algorithm here.
"""

from __future__ import annotations

from aamcore.errors import AamError
from aamcore.steps.landmarks import track_subject
from aamcore.steps.models import build_subject
from curator_gui.model.readiness import build_blocker, project_status


def build_and_track(project, progress=None, *, force: bool = False) -> dict:
    """Build each subject's model and track its clips, doing only what is out of date.

    A model is (re)built when it is missing or older than the subject's newest
    annotation; a clip is (re)tracked when its track is missing or older than the
    model or than its own annotations (``force``: everything).  Missing videos are
    skipped (and named in the result).

    Parameters
    ----------
    progress : callable, optional
        ``progress(done, total)`` over the whole job (may raise ``Cancelled``).

    Returns
    -------
    dict
        ``{"built": [subjects], "tracked": {subject: [clips]}, "lost": {(subject, clip): n}}``.

    Raises
    ------
    AamError
        With the reason in GUI terms when a subject cannot have a model yet
        (too few or too alike annotated frames).
    """
    status = project_status(project)
    why = build_blocker(status)
    if why:
        raise AamError(why)
    plan = []  # (subject, build?, clips to track)
    for s in status.subjects:
        build = force or not s.model or s.model_stale
        clips = [c.clip for c in s.clips if not c.missing and (force or build or not c.tracked or c.stale)]
        plan.append((s.name, build, clips))
    # Weights: building costs about as much as tracking one clip; frames set the rest.
    sizes = []
    for name, build, clips in plan:
        frames = sum(project.clip(name, c).n_frames for c in clips)
        sizes.append(((75 if build else 0), frames))
    total = max(sum(a + b for a, b in sizes), 1)
    base = 0
    out: dict = {"built": [], "tracked": {}, "lost": {}}
    for (name, build, clips), (wb, wt) in zip(plan, sizes, strict=True):
        if build:
            build_subject(project, name, progress=_part(progress, base, wb, total))
            out["built"].append(name)
        base += wb
        if clips:
            tracks = track_subject(project, name, clips, progress=_part(progress, base, wt, total))
            out["tracked"][name] = list(tracks)
            for c, t in tracks.items():
                out["lost"][(name, c)] = int(t.lost.sum())
        base += wt
    if progress is not None:
        progress(total, total)
    return out


def _part(progress, base: int, weight: int, total: int):
    """A progress callback for one part of a job (``base`` .. ``base + weight`` of ``total``)."""
    if progress is None:
        return None

    def cb(done, tot):
        progress(base + int(weight * done / max(tot, 1)), total)

    return cb


def summary(result: dict) -> str:
    """One status-bar line about a :func:`build_and_track` result, naming lost frames."""
    built = ", ".join(result["built"]) or "none"
    n = sum(len(c) for c in result["tracked"].values())
    lost = {k: v for k, v in result["lost"].items() if v}
    text = f"Models built: {built}; {n} clips tracked"
    if lost:
        worst = ", ".join(f"{s}/{c} {v}" for (s, c), v in sorted(lost.items(), key=lambda kv: -kv[1])[:3])
        text += (f"; lost frames: {worst}: annotate a few frames of those clips (Landmarks step), "
                 "then build and track again")
    return text
