"""The steps the CLI and the GUI run on a :class:`~aamcore.project.Project`.

Each step is a plain function over a project: it reads what earlier steps
stored, does the work through the algorithm modules, and stores its result in
the project folder.  ``cli_<command>(project, args)`` adapts a step to the
command line and returns the JSON-able result.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np

from .errors import AamError, LandmarkFileError, ProjectError
from .progress import report


# ---------------------------------------------------------------------------- frame specs
def parse_frames(spec: str | None, n_frames: int, *, path=None) -> list:
    """Parse a frame SPEC: ``all``, ``every:N``, or a list like ``0,12,40``.

    Parameters
    ----------
    spec : str or None
        The spec; None means ``all``.
    n_frames : int
        Frames in the clip (indices must be below it).
    path : path, optional
        Named in the error message.

    Returns
    -------
    list of int
        Sorted, unique frame indices.
    """
    spec = "all" if spec is None else str(spec).strip()
    where = f"--frames {spec!r}"
    if spec == "all":
        return list(range(n_frames))
    if spec.startswith("every:"):
        step = spec[6:]
        if not step.isdigit() or int(step) < 1:
            raise AamError(f"{where}: expected every:N with N a positive integer")
        return list(range(0, n_frames, int(step)))
    try:
        idx = sorted({int(s) for s in spec.split(",") if s.strip() != ""})
    except ValueError:
        raise AamError(f"{where}: expected all, every:N, or a comma-separated list of frame indices") from None
    if not idx:
        raise AamError(f"{where}: no frames named")
    bad = [i for i in idx if not 0 <= i < n_frames]
    if bad:
        raise AamError(f"{where}: frame {bad[0]} out of range (the clip has {n_frames} frames, 0-{n_frames - 1})")
    return idx


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


# ---------------------------------------------------------------------------- landmarks in / out
def import_landmarks(project, subject, clip, file, *, frames=None, reference=False, check_checksum=True, progress=None):
    """Import a landmark file into a clip, as annotations or as reference.

    Parameters
    ----------
    project : Project
    subject, clip : str
    file : path
        iBUG ``.pts`` or menpo ``.ljson`` (one frame: ``frames`` names it),
        dlib imglab XML or CSV (entries in order; ``frames`` names their frames),
        or a landmark-track JSON (every frame of a clip; ``frames`` selects).
    frames : str, optional
        Frame SPEC (see :func:`parse_frames`).
    reference : bool
        Store as reference landmarks (evaluation only) instead of annotations.
    check_checksum : bool
        For a track JSON, require its ``sha256`` to match the clip's video.

    Returns
    -------
    list of int
        The frame indices imported.
    """
    from . import landmark_io as lio

    info = project.clip(subject, clip)
    path = Path(file)
    if not path.is_file():
        raise LandmarkFileError(path, "no such file")
    size = (info.width, info.height)
    fmt = lio.detect_format(path)
    if fmt == "track_json":
        track = lio.read_track_json(path)
        if track.points.shape[0] != info.n_frames:
            raise LandmarkFileError(
                path, f"holds {track.points.shape[0]} frames, but clip {subject}/{clip} has {info.n_frames}"
            )
        if (track.width, track.height) != (None, None) and (track.width, track.height) != size:
            raise LandmarkFileError(path, f"is for {track.width}x{track.height} frames, the clip is {size[0]}x{size[1]}")
        if check_checksum and track.sha256:
            actual = _sha256(project.clip_path(subject, clip))
            if actual != track.sha256:
                raise LandmarkFileError(
                    path,
                    f"was made for another video (sha256 {track.sha256[:12]}..., clip {clip} has {actual[:12]}...); "
                    "use --ignore-checksum to import anyway",
                )
        idx = parse_frames(frames, info.n_frames, path=path)
        pts = track.points[idx]
        for i, p in zip(idx, pts):
            lio.validate_points(p, path, image_size=size)
    else:
        entries = lio.read_landmarks(path, image_size=size)
        if isinstance(entries, lio.LandmarkTrack):  # pragma: no cover - handled above
            entries = [lio.LandmarkEntry(points=p) for p in entries.points]
        if frames is None:
            if len(entries) == 1:
                raise AamError(f"{path}: holds one frame; say which with --frames INDEX")
            raise AamError(f"{path}: holds {len(entries)} frames; say which with --frames")
        idx = parse_frames(frames, info.n_frames, path=path)
        if len(idx) != len(entries):
            raise AamError(f"{path}: holds {len(entries)} frames but --frames names {len(idx)}")
        pts = np.stack([e.points for e in entries])
    # Everything is checked: only now write.
    if reference:
        project.set_reference_landmarks(subject, clip, idx, pts)
        report(progress, len(idx), len(idx))
    else:
        for k, (i, p) in enumerate(zip(idx, pts)):
            project.set_annotation(subject, clip, i, p)
            report(progress, k + 1, len(idx))
    return [int(i) for i in idx]


def load_track(project, subject, clip):
    """The stored track of a clip as a dict of arrays, or None."""
    path = project.track_path(subject, clip)
    if not path.exists():
        return None
    with np.load(path, allow_pickle=False) as z:
        return {k: z[k] for k in z.files}


def frame_landmarks(project, subject, clip):
    """Best landmarks of every frame: annotations over tracked fits.

    Returns
    -------
    points : (N, 68, 2) ndarray
        NaN where a frame has neither.
    kind : (N,) ndarray of str
        ``"annotation"``, ``"tracked"`` or ``""``.
    """
    n = project.clip(subject, clip).n_frames
    pts = np.full((n, 68, 2), np.nan)
    kind = np.full(n, "", dtype=object)
    track = load_track(project, subject, clip)
    if track is not None and "points" in track:
        ok = ~track.get("lost", np.zeros(n, bool)).astype(bool)
        pts[ok] = track["points"][ok]
        kind[ok] = "tracked"
    for i, p in project.annotations(subject, clip).items():
        pts[i] = p
        kind[i] = "annotation"
    return pts, kind


def export_landmarks(project, subject, fmt, out):
    """Write a subject's annotations and fitted tracks, flagged per frame.

    ``coco`` and ``csv`` write one file; ``pts`` and ``ljson`` write a folder
    ``OUT/<clip>/<frame:05d>.<ext>`` plus ``OUT/index.csv`` naming each
    frame's kind (annotation or tracked).

    Returns
    -------
    dict
        Counts of ``annotation`` and ``tracked`` frames written.
    """
    from . import landmark_io as lio
    from .atomic import atomic_write_text

    project.subject(subject)
    entries = []
    for clip in project.clip_names(subject):
        pts, kind = frame_landmarks(project, subject, clip)
        for i in np.flatnonzero(kind != ""):
            entries.append(lio.LandmarkEntry(points=pts[i], clip=clip, frame=int(i), kind=str(kind[i])))
    if not entries:
        raise ProjectError(f"{project.root}: subject {subject!r} has no annotated or tracked frame to export")
    out = Path(out)
    if fmt in ("coco", "csv"):
        (lio.write_coco if fmt == "coco" else lio.write_csv)(out, entries)
    elif fmt in ("pts", "ljson"):
        writer = lio.write_pts if fmt == "pts" else lio.write_ljson
        lines = ["clip,frame,kind,file"]
        for e in entries:
            rel = f"{e.clip}/{e.frame:05d}.{fmt}"
            writer(out / rel, e.points)
            lines.append(f"{e.clip},{e.frame},{e.kind},{rel}")
        atomic_write_text(out / "index.csv", "\n".join(lines) + "\n")
    else:
        raise AamError(f"unknown landmark format {fmt!r} (expected pts, ljson, coco or csv)")
    return {
        "annotation": sum(e.kind == "annotation" for e in entries),
        "tracked": sum(e.kind == "tracked" for e in entries),
    }


# ---------------------------------------------------------------------------- models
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
    from .video import VideoReader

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


def build_subject(project, subject, progress=None):
    """Build and save a subject's AAM from its annotations.

    Returns
    -------
    AAM
    """
    from .errors import ModelError
    from .model import build_aam

    ids, images, shapes = annotated_images(project, subject, progress)
    if not ids:
        raise ModelError(f"{project.root}: subject {subject!r} has no annotated frame; annotate some first")
    s = project.settings
    try:
        aam = build_aam(
            images, shapes,
            shape_variance=s["shape_variance"], texture_variance=s["texture_variance"],
            n_scales=s["n_scales"], reference_pixels=s["reference_pixels"],
        )
    except ModelError as e:
        raise ModelError(f"subject {subject!r}: {e}") from None
    aam.save(project.model_path(subject))
    return aam


def load_model(project, subject):
    """The saved AAM of a subject (ModelError telling to run build if absent)."""
    from .errors import ModelError
    from .model import AAM

    path = project.model_path(subject)
    if not path.exists():
        raise ModelError(f"{project.root}: subject {subject!r} has no model yet; run 'aamcore build' first")
    return AAM.load(path)


def cli_build(project, args):
    import sys
    import time

    from .progress import ProgressBar

    out = {}
    for subject in _subjects(project, args.subject):
        t0 = time.perf_counter()
        aam = build_subject(project, subject, ProgressBar(f"building {subject}: decoding frames"))
        dt = time.perf_counter() - t0
        print(f"built {subject}: modes {aam.n_modes} in {dt:.1f} s", file=sys.stderr)
        out[subject] = {"annotated_frames": aam.n_train, "modes": aam.n_modes, "seconds": round(dt, 2)}
    return {"subjects": out}
