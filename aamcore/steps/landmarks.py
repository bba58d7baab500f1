"""Landmarks in and out of a project, landmark suggestions, and tracking (METHOD §2-3)."""

from __future__ import annotations

import os
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from aamcore.errors import AamError, LandmarkFileError, ProjectError
from aamcore.fitting.fitter import get_fitter
from aamcore.fitting.tracking import track_clip
from aamcore.io.atomic import atomic_write_text
from aamcore.io.landmarks.coco import write_coco
from aamcore.io.landmarks.csv import write_csv
from aamcore.io.landmarks.formats import detect_format, read_landmarks
from aamcore.io.landmarks.ljson import write_ljson
from aamcore.io.landmarks.plausibility import check_face
from aamcore.io.landmarks.pts import write_pts
from aamcore.io.landmarks.track_json import LandmarkTrack, read_track_json
from aamcore.io.landmarks.validation import LandmarkEntry, validate_points
from aamcore.io.video.reader import VideoReader
from aamcore.model.detect import detect_face, place_shape
from aamcore.model.generic_shape import GENERIC_MEAN_SHAPE
from aamcore.progress import report
from aamcore.project.integrity import file_sha256
from aamcore.project.store import cached_model, load_model, load_track, save_track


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
    info = project.clip(subject, clip)
    path = Path(file)
    if not path.is_file():
        raise LandmarkFileError(path, "no such file")
    size = (info.width, info.height)
    fmt = detect_format(path)
    if fmt == "track_json":
        track = read_track_json(path)
        if track.points.shape[0] != info.n_frames:
            raise LandmarkFileError(
                path, f"holds {track.points.shape[0]} frames, but clip {subject}/{clip} has {info.n_frames}"
            )
        if (track.width, track.height) != (None, None) and (track.width, track.height) != size:
            raise LandmarkFileError(
                path, f"is for {track.width}x{track.height} frames, the clip is {size[0]}x{size[1]}")
        if check_checksum and track.sha256:
            actual = file_sha256(project.clip_path(subject, clip))
            if actual != track.sha256:
                raise LandmarkFileError(
                    path,
                    f"was made for another video (sha256 {track.sha256[:12]}..., clip {clip} has {actual[:12]}...); "
                    "use --ignore-checksum to import anyway",
                )
        idx = parse_frames(frames, info.n_frames, path=path)
        pts = track.points[idx]
        for p in pts:
            validate_points(p, path, image_size=size)
    else:
        entries = read_landmarks(path, image_size=size)
        if isinstance(entries, LandmarkTrack):  # pragma: no cover - handled above
            entries = [LandmarkEntry(points=p) for p in entries.points]
        if frames is None:
            if len(entries) == 1:
                raise AamError(f"{path}: holds one frame; say which with --frames INDEX")
            raise AamError(f"{path}: holds {len(entries)} frames; say which with --frames")
        idx = parse_frames(frames, info.n_frames, path=path)
        if len(idx) != len(entries):
            raise AamError(f"{path}: holds {len(entries)} frames but --frames names {len(idx)}")
        pts = np.stack([e.points for e in entries])
    # Well-formed is not enough: the points must draw a face (x and y swapped once imported,
    # built and tracked with "0 lost" at NME 0.98).
    for i, p in zip(idx, pts, strict=True):
        check_face(p, path, size, frame=int(i))
    # Everything is checked: only now write, all frames or none.
    if reference:
        project.set_reference_landmarks(subject, clip, idx, pts)
    else:
        project.import_annotations(subject, clip, dict(zip((int(i) for i in idx), pts, strict=True)))
    report(progress, len(idx), len(idx))
    return [int(i) for i in idx]


def frame_landmarks(project, subject, clip, track=None):
    """Best landmarks of every frame: annotations over tracked fits.

    ``track`` is the clip's stored track when the caller has already loaded it.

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
    track = load_track(project, subject, clip) if track is None else track
    if track is not None:
        ok = ~track.lost
        pts[ok] = track.points[ok]
        kind[ok] = "tracked"
    for i, p in project.annotations(subject, clip).items():
        pts[i] = p
        kind[i] = "annotation"
    return pts, kind


def export_landmarks(project, subject, fmt, out, overwrite=True):
    """Write a subject's annotations and fitted tracks, flagged per frame.

    ``coco`` and ``csv`` write one file; ``pts`` and ``ljson`` write a folder
    ``OUT/<clip>/<frame:05d>.<ext>`` plus ``OUT/index.csv`` naming each
    frame's kind (annotation or tracked).  With ``overwrite=False`` (the CLI without
    ``--overwrite``) an existing file, or a folder that is not empty, is an error.

    Returns
    -------
    dict
        Counts of ``annotation`` and ``tracked`` frames written.
    """
    project.subject(subject)
    out = Path(out)
    if not overwrite:
        if fmt in ("coco", "csv") and os.path.lexists(out):
            raise AamError(f"{out}: exists already; pass --overwrite to replace it, or choose another name")
        if fmt in ("pts", "ljson") and out.is_dir() and any(out.iterdir()):
            raise AamError(f"{out}: folder is not empty; pass --overwrite to write into it, or choose another")
    if fmt in ("coco", "csv") and out.is_dir():
        raise AamError(f"{out}: is a folder; {fmt} exports one file, e.g. {out / ('landmarks.' + fmt)}")
    if fmt in ("pts", "ljson") and out.exists() and not out.is_dir():
        raise AamError(f"{out}: is a file; {fmt} exports a folder of files")
    entries = []
    for clip in project.clip_names(subject):
        pts, kind = frame_landmarks(project, subject, clip)
        for i in np.flatnonzero(kind != ""):
            entries.append(LandmarkEntry(points=pts[i], clip=clip, frame=int(i), kind=str(kind[i])))
    if not entries:
        raise ProjectError(f"{project.root}: subject {subject!r} has no annotated or tracked frame to export")
    if fmt in ("coco", "csv"):
        (write_coco if fmt == "coco" else write_csv)(out, entries)
    elif fmt in ("pts", "ljson"):
        writer = write_pts if fmt == "pts" else write_ljson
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


def annotated_shapes(project, subject):
    """``(frame_ids, shapes (N, 68, 2))`` of a subject's annotations (no decoding)."""
    ids = project.annotated_frames(subject)
    shapes = np.array([project.annotation(subject, c, i) for c, i in ids]).reshape(-1, 68, 2)
    return ids, shapes


@dataclass
class Suggestion:
    """Landmarks the tool proposes for one frame, for the user to correct.

    Attributes
    ----------
    points : (68, 2) ndarray
    confidence : float
        In [0, 1]: 1 when the fit's residual is within twice the median
        residual of the training frames, falling as it grows beyond; 0.3 for
        a bare detector placement.
    kind : str
        ``"aam"`` (the subject's model fitted), ``"detector"`` (a mean face
        placed in the detected face box) or ``"previous"`` (a nearby frame's
        landmarks, when no face was detected and no model exists).
    """

    points: np.ndarray
    confidence: float
    kind: str


def _nearest_landmarks(project, subject, clip, index, max_gap=12):
    pts, kind = frame_landmarks(project, subject, clip)
    have = np.flatnonzero(kind != "")
    have = have[have != index]
    if not len(have):
        return None
    j = have[np.argmin(np.abs(have - index))]
    return pts[j] if abs(j - index) <= max_gap else None


def suggest_landmarks(project, subject, clip, index, image=None) -> Suggestion:
    """Propose landmarks for a frame: the AAM fitted if the subject has one, else a detection.

    Parameters
    ----------
    project : Project
    subject, clip : str
    index : int
        Frame index.
    image : (H, W, 3) uint8 ndarray, optional
        The decoded frame, if the caller has it (saves a decode).
    """
    project.check_frame(subject, clip, index)
    if image is None:
        with VideoReader(project.clip_path(subject, clip)) as r:
            image = r[index]
    near = _nearest_landmarks(project, subject, clip, index)
    aam = cached_model(project, subject)
    if aam is not None:
        init = near
        if init is None:
            box = detect_face(image)
            init = place_shape(aam.full.mean, box, aam.box_calibration) if box is not None else None
        if init is None:
            raise AamError(f"{subject}/{clip}: no face found in frame {index}; place the points by hand")
        res = get_fitter(aam, project.settings.get("fit_algorithm", "sic")).fit(image, init)
        # Training residuals are in-sample: good fits on unseen frames run at about
        # twice them, so confidence starts to fall only beyond that.
        train = 2.0 * float(np.median(aam.levels[-1].residuals))
        ratio = res.error / train if train > 0 and np.isfinite(res.error) else np.inf
        return Suggestion(res.points, float(1.0 / (1.0 + max(0.0, ratio - 1.0))), "aam")
    box = detect_face(image)
    if box is not None:
        return Suggestion(place_shape(GENERIC_MEAN_SHAPE, box), 0.3, "detector")
    if near is not None:
        return Suggestion(near.copy(), 0.2, "previous")
    raise AamError(f"{subject}/{clip}: no face found in frame {index}; place the points by hand")


def track_subject(project, subject, clips=None, algorithm=None, progress=None, motion=None) -> dict:
    """Fit every frame of a subject's clips (all by default) and store the tracks.

    Annotated frames keep their annotations.  Each track also records the
    fitting speed (``fps``) so that ``evaluate`` can report it.  ``motion`` is
    ``track_clip``'s start prediction (project setting ``track_motion``, default "flow").

    Returns
    -------
    dict
        ``{clip: Track}``.
    """
    aam = load_model(project, subject)
    algorithm = algorithm or project.settings.get("fit_algorithm", "sic")
    motion = motion or project.settings.get("track_motion", "flow")
    clips = clips or project.clip_names(subject)
    # A changed video's recorded frame count and annotations may not fit it: refused
    # until the change is accepted (``aamcore invalidate``).
    project.require_fresh([project.clip_path(subject, c) for c in clips], f"tracking {subject}")
    total = sum(project.clip(subject, c).n_frames for c in clips)
    done = 0
    out = {}
    for clip in clips:
        n = project.clip(subject, clip).n_frames

        def step(k, _n, base=done):
            report(progress, base + k, total)

        with VideoReader(project.clip_path(subject, clip)) as reader:
            t0 = time.perf_counter()
            track = track_clip(aam, reader, project.annotations(subject, clip), algorithm, step,
                               motion=motion)
            dt = time.perf_counter() - t0
        track.fps = n / dt if dt > 0 else 0.0
        save_track(project, subject, clip, track)
        out[clip] = track
        done += n
    return out
