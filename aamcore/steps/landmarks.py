"""Landmarks in and out of a project, landmark suggestions, and tracking (METHOD §2-3)."""

from __future__ import annotations

import os
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from aamcore.annotation.complete import completion_model
from aamcore.annotation.predict import carry_points, place_mean
from aamcore.annotation.review import worst_first
from aamcore.annotation.select import crop_feature, detect_box, face_box_track, select_frames
from aamcore.errors import AamError, LandmarkFileError, ProjectError
from aamcore.fitting.fitter import GOOD_SCORE, get_fitter
from aamcore.fitting.tracking import track_clip
from aamcore.io.atomic import atomic_write_text
from aamcore.io.landmarks.coco import write_coco
from aamcore.io.landmarks.csv import write_csv
from aamcore.io.landmarks.formats import detect_format, read_landmarks
from aamcore.io.landmarks.ljson import write_ljson
from aamcore.io.landmarks.plausibility import check_face, outside_problem
from aamcore.io.landmarks.pts import write_pts
from aamcore.io.landmarks.track_json import LandmarkTrack, read_track_json
from aamcore.io.landmarks.validation import LandmarkEntry, validate_points
from aamcore.io.video.reader import VideoReader
from aamcore.model.detect import detect_face, place_shape
from aamcore.progress import report
from aamcore.project.integrity import file_sha256
from aamcore.project.store import cached_model, load_model, load_track, save_track, track_inputs


@dataclass(frozen=True)
class ImportedFrames:
    """What :func:`import_landmarks` imported."""

    #: Frame indices imported.
    frames: list
    #: Annotations left out: their face leaves the image (more than
    #: ``plausibility.MAX_OUTSIDE_POINTS`` points outside it).
    skipped: list


def landmark_file_summary(path) -> dict:
    """What a landmark file holds, before importing it.

    Returns
    -------
    dict
        ``format``: :func:`aamcore.io.landmarks.formats.detect_format`'s name; ``frames``:
        how many frames (entries) it holds; ``clips``: the clips it names (a track JSON,
        or the rows of a CSV or COCO export); ``clip``: the one clip it names, else None;
        ``numbered``: every entry carries its frame number (``--frames`` may be left out).

    Raises
    ------
    LandmarkFileError
        Unreadable, or no landmark file.
    """
    path = Path(path)
    if not path.is_file():
        raise LandmarkFileError(path, "is a folder, not a landmark file" if path.is_dir() else "no such file")
    fmt = detect_format(path)
    if fmt == "track_json":
        track = read_track_json(path)
        return {"format": fmt, "frames": int(track.points.shape[0]), "clip": track.clip,
                "clips": [track.clip] if track.clip else [], "numbered": True}
    entries = read_landmarks(path)
    clips = sorted({e.clip for e in entries if e.clip is not None})
    return {"format": fmt, "frames": len(entries), "clip": clips[0] if len(clips) == 1 else None,
            "clips": clips, "numbered": bool(entries) and all(e.frame is not None for e in entries)}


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
        dlib imglab XML (entries in order; ``frames`` names their frames), CSV or COCO
        (as ``export-landmarks`` writes them: the rows of this clip, by their frame
        numbers; without ``frames`` the annotation rows, or every row as reference or
        when the file holds fitted rows only, as ``export-landmarks --worst`` writes),
        or a landmark-track JSON (every frame of a clip; ``frames`` selects).
    frames : str, optional
        Frame SPEC (see :func:`parse_frames`).
    reference : bool
        Store as reference landmarks (evaluation only) instead of annotations.
    check_checksum : bool
        For a track JSON, require its ``sha256`` to match the clip's video.

    Returns
    -------
    ImportedFrames
        The frame indices imported, and the annotations left out because their face leaves
        the image.

    Notes
    -----
    More than ``MAX_OUTSIDE_POINTS`` points outside the image on most of the frames
    means points for another image size: the file is refused.  On fewer frames it is a
    face leaving the frame: reference landmarks are kept as they are (they are the truth
    there), annotations of those frames are left out (a model cannot learn the texture of
    pixels the frame does not hold).
    """
    idx, pts, skipped = read_import(project, subject, clip, file, frames=frames, reference=reference,
                                    check_checksum=check_checksum)
    # Everything is checked: only now write, all frames or none.
    if reference:
        project.set_reference_landmarks(subject, clip, idx, pts)
    else:
        project.import_annotations(subject, clip, dict(zip((int(i) for i in idx), pts, strict=True)))
    report(progress, len(idx), len(idx))
    return ImportedFrames(idx, skipped)


def read_import(project, subject, clip, file, *, frames=None, reference=False, check_checksum=True):
    """What :func:`import_landmarks` would write, checked, without writing it.

    Returns
    -------
    frames : list of int
        The clip's frames the file's points go onto.
    points : (len(frames), 68, 2) ndarray
    skipped : list of int
        Annotations left out: their face leaves the image.

    Raises
    ------
    AamError
        As :func:`import_landmarks`.
    """
    info = project.clip(subject, clip)
    path = Path(file)
    if not path.is_file():
        raise LandmarkFileError(path, "is a folder, not a landmark file" if path.is_dir() else "no such file")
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
        # A full export holds annotation rows and fitted ones; a file of fitted rows only
        # (export-landmarks --worst, corrected in another tool) is all meant to be imported.
        fitted_only = all(e.kind == "tracked" for e in entries)
        entries = _entries_of_clip(path, entries, clip)
        if all(e.frame is not None for e in entries):
            idx, pts = _numbered_entries(path, entries, clip, info.n_frames, frames, reference or fitted_only)
        else:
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
        check_face(p, path, size, frame=int(i), inside=False)
    # Outside the image: judged over the file (Notes).
    outside = [(int(i), problem) for i, p in zip(idx, pts, strict=True)
               if (problem := outside_problem(p, size))]
    if 2 * len(outside) > len(idx):
        raise LandmarkFileError(path, f"the face lies outside the image on {len(outside)} of the {len(idx)} frames "
                                      f"imported (frame {outside[0][0]}: {outside[0][1]}); not imported")
    skipped = [] if reference else [i for i, _ in outside]
    keep = ~np.isin(idx, skipped)
    return [int(i) for i in np.asarray(idx)[keep]], pts[keep], skipped


def _entries_of_clip(path, entries, clip):
    """The entries of ``clip`` when the file names clips (CSV, COCO from ``export-landmarks``).

    A file that names clips but not this one is refused: its rows are another clip's frames.
    """
    clips = sorted({e.clip for e in entries if e.clip is not None})
    if not clips:
        return entries
    if clip not in clips:
        raise LandmarkFileError(path, f"holds frames of clip{'s' if len(clips) > 1 else ''} {', '.join(clips)}, "
                                      f"not of clip {clip}")
    return [e for e in entries if e.clip == clip]


def _numbered_entries(path, entries, clip, n_frames, frames, every_row):
    """``(frames, points)`` of entries that carry their frame numbers: by number, not by order.

    Without ``frames``: every row (``every_row``: as reference, or a file of fitted rows
    only), else the rows marked ``annotation`` (the fitted rows of a full export are no
    training data).  With it: the frames it names, each of which the file must hold.
    """
    by_frame: dict = {}
    for e in entries:
        if not 0 <= e.frame < n_frames:
            raise LandmarkFileError(path, f"frame {e.frame} is beyond clip {clip}'s {n_frames} frames "
                                          f"(0-{n_frames - 1})")
        if e.frame in by_frame:
            raise LandmarkFileError(path, f"holds frame {e.frame} of clip {clip} twice")
        by_frame[e.frame] = e
    if frames is None:
        idx = sorted(f for f, e in by_frame.items() if every_row or e.kind == "annotation")
        if not idx:
            raise LandmarkFileError(path, f"has no annotation rows for clip {clip}, only fitted ones; import them "
                                          "with --reference, or name the frames with --frames")
    else:
        idx = parse_frames(frames, n_frames, path=path)
        missing = [f for f in idx if f not in by_frame]
        if missing:
            held = sorted(by_frame)
            shown = ", ".join(map(str, held[:8])) + (", ..." if len(held) > 8 else "")
            raise LandmarkFileError(path, f"has no landmarks for frame {missing[0]} of clip {clip} "
                                          f"(it holds {len(held)}: {shown})")
    return idx, np.stack([by_frame[f].points for f in idx])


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


def export_landmarks(project, subject, fmt, out, overwrite=True, worst=None):
    """Write a subject's annotations and fitted tracks, flagged per frame.

    ``coco`` and ``csv`` write one file; ``pts`` and ``ljson`` write a folder
    ``OUT/<clip>/<frame:05d>.<ext>`` plus ``OUT/index.csv`` naming each
    frame's kind (annotation or tracked).  With ``overwrite=False`` (the CLI without
    ``--overwrite``) an existing file, or a folder that is not empty, is an error.

    ``worst=N`` writes only the N tracked frames to check first (:func:`review_frames`:
    lost, then by fit score), with their best fit, for correction in another tool; the
    result then lists them in that order (``"worst"``).

    Returns
    -------
    dict
        Counts of ``annotation`` and ``tracked`` frames written (and ``worst`` with ``worst``).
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
    rows = None
    if worst is not None:
        rows = review_frames(project, subject, worst)
        if not rows:
            raise ProjectError(f"{project.root}: subject {subject!r} has no tracked frame to check; "
                               "run 'aamcore track' first")
        tracks = {c: load_track(project, subject, c) for c in {r["clip"] for r in rows}}
        for r in rows:
            track = tracks[r["clip"]]
            assert track is not None  # review_frames lists tracked clips only
            entries.append(LandmarkEntry(points=track.points[r["frame"]], clip=r["clip"],
                                                 frame=r["frame"], kind="tracked"))
    else:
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
    counts: dict = {
        "annotation": sum(e.kind == "annotation" for e in entries),
        "tracked": sum(e.kind == "tracked" for e in entries),
    }
    if rows is not None:
        counts["worst"] = rows
    return counts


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
        ``"aam"`` (the subject's model fitted), ``"flow"`` (the nearest annotation
        carried by optical flow), ``"detector"`` (a mean face placed in the detected
        face box) or ``"previous"`` (a nearby frame's landmarks, when no face was
        detected and no model exists).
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
    """Propose landmarks for a frame (the editor's Suggest): :func:`predict_landmarks`.

    The subject's AAM fitted if it has one (and the fit is trusted), else the nearest
    annotation of the clip carried by optical flow, else a mean face on a detection.

    Parameters
    ----------
    project : Project
    subject, clip : str
    index : int
        Frame index.
    image : (H, W, 3) uint8 ndarray, optional
        The decoded frame, if the caller has it (saves a decode).
    """
    return predict_landmarks(project, subject, clip, index, image=image)


def open_clip(project, subject, clip, cache_size: int = 64) -> VideoReader:
    """A reader of a project clip that is about to be read through.

    The clip was probed in full when it was added; skipping the tail check saves
    decoding its last group of pictures again on every read-through (0.7 s for an HD
    clip), and a damaged frame there still raises when it is reached.
    """
    return VideoReader(project.clip_path(subject, clip), cache_size=cache_size, check_tail=False)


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
    # What the tracks are made from, read before the model and the annotations are (so a
    # change made meanwhile shows them as out of date, never the reverse).
    model_digest = file_sha256(project.model_path(subject)) if project.model_path(subject).exists() else None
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

        inputs = track_inputs(project, subject, clip, model_digest)
        # Read once, in order: no cache (the backward pass holds the frames it needs;
        # 41 cached 1080p frames were 256 MB for nothing); require_fresh above checked the
        # clip's checksum.
        with open_clip(project, subject, clip, cache_size=0) as reader:
            t0 = time.perf_counter()
            track = track_clip(aam, reader, project.annotations(subject, clip), algorithm, step,
                               motion=motion)
            dt = time.perf_counter() - t0
        track.fps = n / dt if dt > 0 else 0.0
        save_track(project, subject, clip, track, inputs)
        out[clip] = track
        done += n
    return out


# ------------------------------------------------------------ the annotation loop (issue 16)
#: k-means suggestions keep more than this many frames from each other and from the
#: annotated frames of the same clip, where their cluster has such a member
#: (neighbouring frames were suggested together: d19 156 and 158, d0 40 and 41).
SUGGEST_GAP = 5


def suggest_frames(project, subject, n=8, *, method="kmeans", seed=0, clips=None, progress=None) -> list:
    """``n`` diverse frames of a subject's clips to annotate next.

    Every frame of every clip is a candidate (a long clip: every k-th, at most ~300 per
    clip); its feature is the face crop of a detection (:mod:`aamcore.annotation.select`).
    Frames already annotated count as chosen, so the suggestions complement them; k-means
    suggestions keep more than :data:`SUGGEST_GAP` frames from them and from each other.

    Parameters
    ----------
    project : Project
    subject : str
    n : int
        Frames to suggest (>= 1).
    method : {"kmeans", "fps"}
        k-means medoids (typical frames of each cluster) or farthest-point sampling.
    seed : int
        k-means seed: the same project and seed give the same frames.
    clips : list of str, optional
        Only these clips (default: all of the subject's).
    progress : callable, optional

    Returns
    -------
    list of dict
        ``{"clip", "frame"}`` in the order to annotate them.
    """
    project.subject(subject)
    clips = clips or project.clip_names(subject)
    if not clips:
        raise AamError(f"{project.root}: subject {subject!r} has no clips; add one with "
                       f"'aamcore add-clip {project.root} --subject {subject} CLIP'")
    sizes = [project.clip(subject, c).n_frames for c in clips]
    total = sum(sizes)
    feats, ids = [], []
    done = 0
    for clip, n_frames in zip(clips, sizes, strict=True):
        stride = max(1, n_frames // 300)
        cand = list(range(0, n_frames, stride))
        ann = set(project.annotated_indices(subject, clip))
        cand = sorted(set(cand) | ann)
        images, boxes = [], []
        with VideoReader(project.clip_path(subject, clip)) as reader:
            for k, i in enumerate(cand):
                img = reader[i]
                images.append(img)
                # The head moves little between neighbouring frames: detect on every 3rd
                # candidate and fill the rest from the nearest detection.
                boxes.append(detect_box(img) if k % 3 == 0 or i in ann else None)
                report(progress, done + (i + 1), total)
        filled = face_box_track(boxes)
        for i, img, box in zip(cand, images, filled, strict=True):
            if np.isfinite(box).all():
                feats.append(crop_feature(img, box))
                ids.append((clip, i))
        done += n_frames
    if not ids:
        raise AamError(f"subject {subject!r}: no face found in any frame of {', '.join(clips)}")
    annotated = {(c, i) for c, i in project.annotated_frames(subject)}
    chosen = [k for k, fid in enumerate(ids) if fid in annotated]
    # clips far apart: a gap never spans two clips
    offset = {c: k * (max(sizes) + 10 * SUGGEST_GAP) for k, c in enumerate(clips)}
    positions = np.array([offset[c] + i for c, i in ids], dtype=np.float64)
    picks = select_frames(np.array(feats), n, method=method, seed=seed, chosen=chosen,
                          positions=positions, gap=SUGGEST_GAP)
    return [{"clip": ids[k][0], "frame": int(ids[k][1])} for k in picks]


#: Frames from the nearest annotation within which its points carried by flow are preferred
#: to an untrusted model fit.
FLOW_TRUST_GAP = 5


def _nearest_annotation(project, subject, clip, index):
    ann = project.annotated_indices(subject, clip)
    ann = [a for a in ann if a != index]
    if not ann:
        return None
    return int(min(ann, key=lambda a: (abs(a - index), a)))


#: Annotated frames of other clips tried as the flow's source (nearest frame index first).
CROSS_CLIP_TRIES = 2
#: Fraction of points the rigid flow must keep between two clips to be trusted.
CROSS_CLIP_INLIERS = 0.5


def _carry_from_other_clip(project, subject, clip, index, image):
    info = project.clip(subject, clip)
    cands = [(abs(i - index), c, i) for c, i in project.annotated_frames(subject)
             if c != clip and (project.clip(subject, c).width, project.clip(subject, c).height)
             == (info.width, info.height)]
    for _, c, i in sorted(cands)[:CROSS_CLIP_TRIES]:
        with VideoReader(project.clip_path(subject, c)) as r:
            src = r[i]
        pts = carry_points(src, image, project.annotation(subject, c, i), min_inliers=CROSS_CLIP_INLIERS)
        if pts is not None:
            return pts
    return None


def completion_shape_model(project, subject):
    """The shape model that completes the untouched points after a drag
    (:func:`aamcore.annotation.complete.complete_shape`): a PCA of the subject's
    annotations (99.5 % of the variance; the AAM's own fitting shape model completes no
    better: GRID s1, 18 annotations, 7.0 moves per frame either way), None with fewer
    than 3 (the completion is then a similarity)."""
    _, shapes = annotated_shapes(project, subject)
    return completion_model(shapes)


def predict_landmarks(project, subject, clip, index, image=None, reader=None) -> Suggestion:
    """The best available prediction of a frame's points, for the user to correct.

    In this order (issue 16): the subject's current AAM fitted to the frame (started from
    its tracked fit, else from the nearest annotation carried by optical flow, else a
    detection), when the fit is trusted; the points of the nearest annotated frame of the
    clip carried by pyramidal Lucas-Kanade flow; the subject's mean annotated shape (the
    generic face with no annotation) placed on a face detection.

    Parameters
    ----------
    project : Project
    subject, clip : str
    index : int
    image : (H, W, 3) uint8 ndarray, optional
        The decoded frame, if the caller has it.
    reader : VideoReader, optional
        An open reader of the clip (the nearest annotated frame is decoded from it).

    Returns
    -------
    Suggestion
        ``kind`` is ``"aam"``, ``"flow"``, ``"detector"`` or ``"previous"``.
    """
    project.check_frame(subject, clip, index)
    own = reader is None
    if own:
        reader = VideoReader(project.clip_path(subject, clip))
    try:
        if image is None:
            image = reader[index]
        carried = None
        j = _nearest_annotation(project, subject, clip, index)
        if j is not None:
            carried = carry_points(reader[j], image, project.annotation(subject, clip, j))
        else:
            # No annotation in this clip: another take of the same person (same camera,
            # same framing in a corpus like GRID) often matches well enough for the flow;
            # half the points of the face must survive forward and back.
            carried = _carry_from_other_clip(project, subject, clip, index, image)
            j = -(10**9) if carried is not None else None  # far: an untrusted fit wins over it
        aam = cached_model(project, subject)
        if aam is not None:
            track = load_track(project, subject, clip)
            inits = []
            if track is not None and track.usable(index) and not track.annotated[index]:
                inits.append(track.points[index])
            if carried is not None:
                inits.append(carried)
            if not inits:
                box = detect_face(image)
                if box is not None:
                    inits.append(place_shape(aam.full.mean, box, aam.box_calibration))
            fitter = get_fitter(aam, project.settings.get("fit_algorithm", "sic"))
            fits = [fitter.fit(image, s) for s in inits]
            if fits:
                best = min(fits, key=lambda r: r.score)
                # An untrusted fit still beats flow carried from a distant annotation
                # (simulated annotator, d3: 50-60 of 68 points off at 20+ frames).
                if best.score <= GOOD_SCORE or carried is None or abs(j - index) > FLOW_TRUST_GAP:
                    # score 0.5 or less: sure; 1 (the tracker's limit): 0.5; 1.5 or more: 0
                    return Suggestion(best.points, float(np.clip(1.5 - best.score, 0.0, 1.0)), "aam")
        if carried is not None:
            return Suggestion(carried, 0.5, "flow")
        box = detect_box(image)
        if box is not None:
            _, shapes = annotated_shapes(project, subject)
            return Suggestion(place_mean(box, shapes if len(shapes) else None), 0.3, "detector")
        near = _nearest_landmarks(project, subject, clip, index)
        if near is not None:
            return Suggestion(near.copy(), 0.2, "previous")
        raise AamError(f"{subject}/{clip}: no face found in frame {index}; place the points by hand")
    finally:
        if own:
            reader.close()


def review_frames(project, subject, n=None, clips=None) -> list:
    """Tracked frames of a subject to check, worst first (lost, then by fit score).

    Frames annotated since the track was made are left out.

    Returns
    -------
    list of dict
        ``{"clip", "frame", "score", "lost"}``; empty when no clip is tracked.
    """
    clips = clips or project.clip_names(subject)
    tracks = {}
    skip = set()
    for c in clips:
        t = load_track(project, subject, c)
        if t is not None:
            tracks[c] = t
            skip |= {(c, i) for i in project.annotated_indices(subject, c)}
    rows = worst_first(tracks, n, skip=skip)
    return [{"clip": c, "frame": i, "score": s, "lost": lost} for c, i, s, lost in rows]
