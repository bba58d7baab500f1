"""The GUI's long actions as plain functions of a project (Qt-free, testable without a window).

The window runs them on a worker with progress in the status bar; tests call them
directly.  Each is a sequence of ``aamcore.steps`` calls: no algorithm here.
"""

from __future__ import annotations

from aamcore.errors import AamError
from aamcore.steps.landmarks import track_subject
from aamcore.steps.models import build_subject
from curator_gui.model.readiness import build_blocker, project_status, video_changed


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
        usable = [c for c in s.clips if not (c.missing or c.changed)]
        clips = [c.clip for c in usable if force or build or not c.tracked or c.stale]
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
    text = f"Models built: {built}; {n} clip{'' if n == 1 else 's'} tracked"
    if lost:
        worst = ", ".join(f"{s}/{c} {v}" for (s, c), v in sorted(lost.items(), key=lambda kv: -kv[1])[:3])
        text += (f"; lost frames: {worst}: annotate a few frames of those clips (Landmarks step), "
                 "then build and track again")
    return text


def _clip_paths(project):
    """``(subject, clip, path)`` of every clip of both subjects; ``path`` None where the
    manifest's place for it is not a safe one inside the project."""
    for s in (project.source, project.target):
        for c in project.clip_names(s):
            try:
                yield s, c, project.clip_path(s, c)
            except AamError:
                yield s, c, None


def missing_clips(project) -> list:
    """``(subject, clip, path)`` of every clip whose video file is not where the project says."""
    return [(s, c, path if path is not None else project.root / project.clip(s, c).file)
            for s, c, path in _clip_paths(project) if path is None or not path.exists()]


def changed_clips(project) -> list:
    """``(subject, clip, path)`` of every clip whose video file is there but is not the one
    the clip was added with (another checksum: replaced, re-encoded, truncated, not a video).

    The same test as the status panel's (:func:`readiness.video_changed`).
    """
    # path None or not there: missing_clips reports it.
    return [(s, c, path) for s, c, path in _clip_paths(project)
            if path is not None and path.exists() and video_changed(project, s, c)]


def locate_clip(project, subject: str, clip: str, new_path) -> dict:
    """Point a clip at a video file again (its file was moved or deleted).

    A linked clip gets its link re-made to ``new_path``; a copied clip gets a copy of
    it, both at the place the manifest records (atomically).  If the file is not the
    one the project was made with (another checksum), what was derived from the old
    video (tracks, models, mappings, exports) is removed through
    ``Project.invalidate_clip`` and the clip is probed again; annotations are kept.

    Returns
    -------
    dict
        ``{"same": bool, "removed": [paths]}``.
    """
    import os
    from pathlib import Path

    from aamcore.io.atomic import TEMP_SUFFIX, atomic_write_bytes
    from aamcore.io.video.reader import probe
    from aamcore.project.integrity import file_sha256

    new_path = Path(new_path).expanduser().resolve()
    probe(new_path)  # a VideoError naming the file if it is not a readable video
    c = project.clip(subject, clip)
    dest = project.root / c.file
    with project.writing("locate-clip"):
        dest.parent.mkdir(parents=True, exist_ok=True)
        if c.link:
            # A temp name the project recognises (and clears if this process dies here).
            tmp = dest.with_name(f".{dest.name}.{os.getpid()}{TEMP_SUFFIX}")
            if os.path.lexists(tmp):
                os.unlink(tmp)
            os.symlink(new_path, tmp)
            os.replace(tmp, dest)  # atomic: the old (broken) link or the new one, never none
        else:
            atomic_write_bytes(dest, new_path.read_bytes())
        project.clip_path(subject, clip)  # the recorded place is still inside the project
    same = c.sha256 is None or file_sha256(dest) == c.sha256
    removed = [] if same else project.invalidate_clip(subject, clip)
    return {"same": same, "removed": removed}
