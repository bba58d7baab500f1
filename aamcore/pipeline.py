"""The steps the CLI and the GUI run on a :class:`~aamcore.project.Project`.

Each step is a plain function over a project: it reads what earlier steps
stored, does the work through the algorithm modules, and stores its result in
the project folder.  ``cli_<command>(project, args)`` adapts a step to the
command line and returns the JSON-able result.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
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


# ---------------------------------------------------------------------------- correspondence


@dataclass
class ExpressionData:
    """A subject's training frames and their expressions (METHOD §4).

    Attributes
    ----------
    frame_ids : list of (clip, index)
        Frames of the training clips that have landmarks (annotated or tracked).
    points : (N, 68, 2) ndarray
    distances : (N, 6) ndarray
        The distance vector of each frame.
    reference : (clip, index)
        The reference frame used (the chosen one, else the suggestion).
    dbar : (N, 6) ndarray
        Distances normalised by the reference frame's (Eq. 8).
    images : (N, s, s) ndarray
        Expression Images in [0, 1] (the library's default size unless asked).
    """

    frame_ids: list
    points: np.ndarray
    distances: np.ndarray
    reference: tuple
    dbar: np.ndarray
    images: np.ndarray

    def row(self, frame_id) -> int:
        """Row of a frame id (AamError if the frame is not among them)."""
        try:
            return self.frame_ids.index((frame_id[0], int(frame_id[1])))
        except ValueError:
            raise AamError(f"frame {frame_id[0]}:{frame_id[1]} is not a training frame with landmarks") from None


def training_landmarks(project, subject):
    """Landmarks of every frame of a subject's training clips that has them.

    Returns
    -------
    frame_ids : list of (clip, index)
    points : (N, 68, 2) ndarray
    """
    ids, pts = [], []
    for clip in project.training_clips(subject):
        p, kind = frame_landmarks(project, subject, clip)
        ok = np.flatnonzero(kind != "")
        ids += [(clip, int(i)) for i in ok]
        pts.append(p[ok])
    if not ids:
        raise ProjectError(f"{project.root}: subject {subject!r} has no annotated frame; annotate some first")
    return ids, np.concatenate(pts)


def suggest_reference(project, subject):
    """The suggested reference frame ``(clip, index)``: the widest inner-lip opening
    among frames with the eyes open at least as wide as usual (see
    :func:`aamcore.expression.suggest_reference`)."""
    from .expression import suggest_reference as widest

    ids, pts = training_landmarks(project, subject)
    return ids[widest(pts)]


def expression_data(project, subject, size: int | None = None) -> ExpressionData:
    """Distance vectors, normalised distances and Expression Images of a subject's training frames."""
    from .expression import distance_vector, expression_image, normalised_distances

    ids, pts = training_landmarks(project, subject)
    d = distance_vector(pts)
    ref = project.reference_frame(subject)
    if ref is None or ref not in ids:
        ref = suggest_reference(project, subject)
    dbar = normalised_distances(d, d[ids.index(ref)])
    images = expression_image(dbar) if size is None else expression_image(dbar, size=size)
    return ExpressionData(ids, pts, d, ref, dbar, images)


@dataclass
class SsimMatrix:
    """SSIM of every source training frame's EI against every target's."""

    matrix: np.ndarray
    source_ids: list
    target_ids: list


def _ids_to_arrays(ids):
    return np.array([c for c, _ in ids], dtype=str), np.array([i for _, i in ids], dtype=np.int64)


def _ids_from_arrays(clips, idx):
    return [(str(c), int(i)) for c, i in zip(clips, idx)]


def compute_ssim(project, progress=None, *, source=None, target=None) -> SsimMatrix:
    """The SSIM matrix of source x target training EIs, cached in the project.

    The cache is keyed by a digest of both subjects' EIs, so it is recomputed
    only when landmarks or reference frames change.
    """
    from .atomic import atomic_save_npz
    from .ssim import ssim_matrix

    source = source or expression_data(project, project.source)
    target = target or expression_data(project, project.target)
    key = hashlib.sha256(source.images.tobytes() + target.images.tobytes()).hexdigest()
    path = project.ssim_path()
    if path.exists():
        try:
            with np.load(path, allow_pickle=False) as z:
                if str(z["key"]) == key:
                    return SsimMatrix(
                        z["matrix"],
                        _ids_from_arrays(z["source_clips"], z["source_index"]),
                        _ids_from_arrays(z["target_clips"], z["target_index"]),
                    )
        except (OSError, KeyError, ValueError):
            pass  # a stale or damaged cache is simply recomputed
    S = ssim_matrix(source.images, target.images, data_range=1.0, progress=progress)
    sc, si = _ids_to_arrays(source.frame_ids)
    tc, ti = _ids_to_arrays(target.frame_ids)
    atomic_save_npz(path, key=np.array(key), matrix=S, source_clips=sc, source_index=si, target_clips=tc, target_index=ti)
    return SsimMatrix(S, source.frame_ids, target.frame_ids)


@dataclass
class Candidates:
    """Candidate target frames per source frame (SD >= delta), best first."""

    delta: float
    top_k: int
    source_ids: list
    target_ids: list
    indices: np.ndarray  # (N, K) target rows, -1 = none
    scores: np.ndarray  # (N, K)
    counts: np.ndarray  # (N,)


def candidates(project, delta=None, top_k: int = 5, progress=None, ssim: SsimMatrix | None = None) -> Candidates:
    """Candidates of every source training frame (delta from the data when None)."""
    from .correspondence import candidates as ranked
    from .correspondence import default_delta

    ssim = ssim or compute_ssim(project, progress)
    if delta is None:
        delta = default_delta(ssim.matrix, top_k)
    idx, sc, counts = ranked(ssim.matrix, float(delta), top_k)
    return Candidates(float(delta), int(top_k), ssim.source_ids, ssim.target_ids, idx, sc, counts)


def load_pairs(project):
    """The accepted pairs of the project (an empty PairSet if none yet)."""
    import json

    from .correspondence import PairSet
    from .errors import FileFormatError

    path = project.pairs_path()
    if not path.exists():
        return PairSet()
    try:
        return PairSet.from_json(json.loads(path.read_text(encoding="utf-8")))
    except (OSError, ValueError, UnicodeDecodeError) as e:
        raise FileFormatError(path, f"not a readable pairs file ({e})") from None
    except AamError as e:
        raise FileFormatError(path, str(e)) from None


def save_pairs(project, pairs) -> None:
    """Store the accepted pairs (atomically)."""
    from .atomic import atomic_write_json

    atomic_write_json(project.pairs_path(), pairs.to_json())


def auto_accept(project, max_pairs: int = 100, progress=None, replace: bool = True):
    """The automatic mode: accept up to ``max_pairs`` pairs covering the source's expressions.

    With ``replace`` (default) earlier automatic pairs are dropped first;
    pairs a person accepted are kept and their source frames are not re-paired.
    """
    from .correspondence import auto_pairs

    source = expression_data(project, project.source)
    target = expression_data(project, project.target)
    ssim = compute_ssim(project, progress, source=source, target=target)
    pairs = load_pairs(project)
    if replace:
        for p in [p for p in pairs if p.how == "auto"]:
            pairs.reject(p.source)
    manual = {p.source for p in pairs}
    rows = [k for k, fid in enumerate(ssim.source_ids) if fid not in manual]
    chosen = auto_pairs(
        ssim.matrix[rows], source.dbar[rows], max_pairs=max_pairs,
        source_ids=[ssim.source_ids[k] for k in rows],
    )
    for r, j in chosen:
        i = rows[r]
        pairs.accept(ssim.source_ids[i], ssim.target_ids[j], ssim=float(ssim.matrix[i, j]), how="auto")
    save_pairs(project, pairs)
    return pairs


def parse_pair(text: str):
    """Parse ``SRC_CLIP:I=TGT_CLIP:J`` into two frame ids."""
    from .project import parse_frame_id

    left, sep, right = str(text).partition("=")
    if not sep:
        raise AamError(f"pair {text!r}: expected SRC_CLIP:I=TGT_CLIP:J, e.g. pripzn:12=priazn:30")
    return parse_frame_id(left), parse_frame_id(right)


def _quantiles(x) -> dict:
    x = np.asarray(x, dtype=float)
    x = x[np.isfinite(x)]
    if x.size == 0:
        return {}
    q = np.percentile(x, [5, 25, 50, 75, 95])
    return {"min": float(x.min()), "p5": q[0], "p25": q[1], "median": q[2], "p75": q[3], "p95": q[4], "max": float(x.max())}


def cli_reference(project, args):
    import sys

    from .project import format_frame_id, parse_frame_id

    if args.frame:
        fid = parse_frame_id(args.frame)
        project.clip(args.subject, fid[0])
        how = "set"
    else:
        fid = suggest_reference(project, args.subject)
        how = "suggested"
    project.set_reference_frame(args.subject, fid)
    data = expression_data(project, args.subject)
    d = data.distances[data.row(fid)] if fid in data.frame_ids else None
    print(f"{args.subject}: reference frame {format_frame_id(fid)} ({how})", file=sys.stderr)
    return {"subject": args.subject, "frame": format_frame_id(fid), "how": how,
            "distances": None if d is None else [float(v) for v in d]}


def cli_candidates(project, args):
    import sys

    from .progress import ProgressBar
    from .project import format_frame_id

    c = candidates(project, args.delta, args.top, ProgressBar("SSIM of expression images"))
    S = compute_ssim(project).matrix
    best = np.sort(np.where(np.isnan(S), -np.inf, S), axis=1)[:, ::-1]
    k = min(args.top, S.shape[1])
    print(
        f"{len(c.source_ids)} source x {len(c.target_ids)} target frames; delta {c.delta:.4f}; "
        f"median {np.median(c.counts):.0f} candidates per source frame",
        file=sys.stderr,
    )
    rows = []
    for i, fid in enumerate(c.source_ids):
        ok = c.indices[i] >= 0
        rows.append({
            "source": format_frame_id(fid),
            "count": int(c.counts[i]),
            "candidates": [{"target": format_frame_id(c.target_ids[j]), "ssim": float(s)}
                           for j, s in zip(c.indices[i][ok], c.scores[i][ok])],
        })
    return {
        "delta": c.delta, "top": c.top_k, "source_frames": len(c.source_ids), "target_frames": len(c.target_ids),
        "median_count": float(np.median(c.counts)),
        "ssim": {"all": _quantiles(S), "best": _quantiles(best[:, 0]), "kth_best": _quantiles(best[:, k - 1])},
        "frames": rows,
    }


def cli_accept(project, args):
    import sys

    if args.auto:
        pairs = auto_accept(project, max_pairs=args.max)
        n_auto = sum(p.how == "auto" for p in pairs)
        print(f"accepted {n_auto} automatic pairs ({len(pairs)} in all)", file=sys.stderr)
    else:
        parsed = [parse_pair(t) for t in args.pair]
        source = expression_data(project, project.source)
        target = expression_data(project, project.target)
        ssim = compute_ssim(project, source=source, target=target)
        pairs = load_pairs(project)
        for s, t in parsed:  # check everything before changing anything
            project.clip(project.source, s[0]), project.clip(project.target, t[0])
            source.row(s), target.row(t)
        for s, t in parsed:
            pairs.accept(s, t, ssim=float(ssim.matrix[source.row(s), target.row(t)]), how="manual")
        save_pairs(project, pairs)
        print(f"accepted {len(parsed)} pairs ({len(pairs)} in all)", file=sys.stderr)
    targets = {p.target for p in pairs}
    return {"pairs": len(pairs), "distinct_target_frames": len(targets),
            "auto": sum(p.how == "auto" for p in pairs), "manual": sum(p.how == "manual" for p in pairs)}


# ---------------------------------------------------------------------------- mappings
#: Mapping methods trained by default (METHOD §5), in display order.
MAPPING_METHODS = ("theobald", "ridge", "sparse", "gp")
#: The three parameter sets and the FrameParams field of each.
PARTS = {"upper": "u", "lower": "l", "texture": "t"}


def frame_params(project, subject, frame_ids, aam=None, progress=None) -> dict:
    """u, l, t (and similarities) of frames, from their landmarks and images.

    Returns
    -------
    dict of str to ndarray
        ``u`` (N, a), ``l`` (N, b), ``t`` (N, c), ``sim_upper`` / ``sim_lower`` /
        ``sim_full`` (N, 4), ``points`` (N, 68, 2).
    """
    from .video import VideoReader

    aam = aam or load_model(project, subject)
    by_clip = {}
    for k, (clip, i) in enumerate(frame_ids):
        by_clip.setdefault(clip, []).append((k, i))
    rows = [None] * len(frame_ids)
    pts_all = np.zeros((len(frame_ids), 68, 2))
    done = 0
    for clip, items in by_clip.items():
        pts, kind = frame_landmarks(project, subject, clip)
        with VideoReader(project.clip_path(subject, clip)) as reader:
            for k, i in sorted(items, key=lambda e: e[1]):
                if kind[i] == "":
                    raise ProjectError(f"{subject}/{clip}: frame {i} has no landmarks (annotate it or run 'aamcore track')")
                rows[k] = aam.project_frame(reader[i], pts[i])
                pts_all[k] = pts[i]
                done += 1
                report(progress, done, len(frame_ids))
    out = {f: np.stack([getattr(r, f) for r in rows]) for f in ("u", "l", "t", "sim_full", "sim_upper", "sim_lower")}
    out["points"] = pts_all
    return out


@dataclass
class PairData:
    """The parameters of both frames of every accepted pair."""

    source_ids: list
    target_ids: list
    source: dict  # frame_params of the source frames
    target: dict  # frame_params of the target frames

    def X(self, part):
        return self.source[PARTS[part]]

    def Y(self, part):
        return self.target[PARTS[part]]


def pair_data(project, pairs=None, source_aam=None, target_aam=None, progress=None) -> PairData:
    """Parameters of the accepted pairs (ModelError when there are too few)."""
    from .errors import ModelError

    pairs = list(pairs if pairs is not None else load_pairs(project))
    if len(pairs) < 3:
        raise ModelError(
            f"{project.root}: {len(pairs)} accepted pairs; at least 3 are needed to learn a mapping "
            "(accept pairs, or run 'aamcore accept --auto')"
        )
    sids = [p.source for p in pairs]
    tids = [p.target for p in pairs]
    src = frame_params(project, project.source, sids, source_aam)
    tgt = frame_params(project, project.target, tids, target_aam)
    return PairData(sids, tids, src, tgt)


def theobald_maps(source_aam, target_aam) -> dict:
    """Theobald et al.'s W for upper, lower and texture (no pairs needed)."""
    from .mapping import theobald_shape_map, theobald_texture_map

    src_ref, tgt_ref = source_aam.reference, target_aam.reference
    n_ch = source_aam.texture.n_channels

    def warp(mode):
        # Source reference texture -> target reference frame: sample the (extended)
        # source reference image where each target mask pixel falls under the
        # source reference shape (same markup, target triangulation).
        img = src_ref.extend(src_ref.texture_to_image(np.asarray(mode).reshape(-1, n_ch)))
        return tgt_ref.warp_to_reference(img, src_ref.shape).ravel()

    return {
        "upper": theobald_shape_map(source_aam.upper.mean, source_aam.upper.components,
                                    target_aam.upper.mean, target_aam.upper.components),
        "lower": theobald_shape_map(source_aam.lower.mean, source_aam.lower.components,
                                    target_aam.lower.mean, target_aam.lower.components),
        "texture": theobald_texture_map(source_aam.texture.components, target_aam.texture.components, warp),
    }


def _regressor(method, part, data, theobald=None):
    from .mapping import make_regressor, resolve_method, shape_prior_options

    m = resolve_method(method, part)
    if m == "theobald":
        return make_regressor("theobald", W=theobald[part]).fit()
    tc = np.array([hash(t) for t in data.target_ids])  # group CV folds by target frame
    return make_regressor(m, **shape_prior_options(m, part, theobald)).fit(data.X(part), data.Y(part), groups=tc)


def save_mapping(project, method, regs) -> None:
    """Store one method's three regressors in ``mappings/<method>.npz``."""
    from .atomic import atomic_save_npz

    arrays = {}
    for part, reg in regs.items():
        arrays.update({f"{part}.{k}": v for k, v in reg.to_arrays().items()})
    atomic_save_npz(project.mapping_path(method), **arrays)


def load_mapping(project, method) -> dict:
    """One method's trained regressors ``{"upper", "lower", "texture"}``."""
    from .errors import ModelError
    from .mapping import Regressor

    path = project.mapping_path(method)
    if not path.exists():
        raise ModelError(f"{project.root}: no trained '{method}' mapping; run 'aamcore train' first")
    try:
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except Exception as e:  # zip/numpy raise many types for a damaged file
        raise ModelError(f"{path}: cannot read mapping file ({type(e).__name__})") from None
    regs = {}
    for part in PARTS:
        sub = {k.split(".", 1)[1]: v for k, v in arrays.items() if k.startswith(part + ".")}
        if not sub:
            raise ModelError(f"{path}: no {part} mapping in the file")
        regs[part] = Regressor.from_arrays(sub, where=f"{path} ({part})")
    return regs


def _one_blas_thread(fn):
    """Run ``fn`` with BLAS limited to one thread: its products are small, and a
    multi-threaded OpenBLAS spends more time synchronising than computing (measured
    14x slower on sparse cross-validation on a loaded 2-core machine)."""
    import functools

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        from .model import single_threaded_blas

        with single_threaded_blas():
            return fn(*args, **kwargs)

    return wrapper


@_one_blas_thread
def train(project, methods=None, progress=None, data=None) -> dict:
    """Learn W_u, W_l, W_t for each method from the accepted pairs, and save them.

    Returns
    -------
    dict
        ``{method: {"upper": Regressor, "lower": ..., "texture": ...}}``.
    """
    methods = list(methods or MAPPING_METHODS)
    src, tgt = load_model(project, project.source), load_model(project, project.target)
    data = data or pair_data(project, source_aam=src, target_aam=tgt)
    # Theobald's shape maps are also the learnt linear methods' prior (mapping.shape_prior_options).
    theo = theobald_maps(src, tgt)
    out = {}
    for k, method in enumerate(methods):
        regs = {part: _regressor(method, part, data, theo) for part in PARTS}
        save_mapping(project, method, regs)
        out[method] = regs
        report(progress, k + 1, len(methods))
    return out


def _reconstructors(target_aam):
    """Target-model reconstructions used by the mapping measures (METHOD §7)."""
    up, lo, tex = target_aam.upper, target_aam.lower, target_aam.texture

    def shapes(u, l):  # noqa: E741
        # All 37 + 34 = 71 points, in the model's mean frame (image pixels at mean scale).
        a = up.mean[None] + (u @ up.components).reshape(len(u), -1, 2)
        b = lo.mean[None] + (l @ lo.components).reshape(len(l), -1, 2)
        return np.concatenate([a, b], axis=1)

    def textures(t):
        return tex.mean[None] + t @ tex.components

    return shapes, textures


@_one_blas_thread
def evaluate_mappings(project, methods=None, progress=None, data=None) -> dict:
    """Leave-one-out RMSE of reconstructed shape and texture per method and the mean predictor.

    Held-out pairs take with them every pair sharing their target frame or
    with a source frame within 2 frames (METHOD §7).
    """
    from .mapping import leave_one_out, make_regressor

    methods = [m for m in (methods or MAPPING_METHODS) if m != "mean"] + ["mean"]
    src, tgt = load_model(project, project.source), load_model(project, project.target)
    data = data or pair_data(project, source_aam=src, target_aam=tgt)
    shapes, textures = _reconstructors(tgt)
    theo = theobald_maps(src, tgt)  # also the learnt linear shape maps' prior
    out = {}
    for k, method in enumerate(methods):
        pred = {}
        for part in PARTS:
            if method == "theobald":  # no training: the same W for every held-out pair
                pred[part] = make_regressor("theobald", W=theo[part]).fit().predict(data.X(part))
            else:
                from .mapping import resolve_method

                from .mapping import shape_prior_options

                m = resolve_method(method, part)
                options = shape_prior_options(m, part, theo)
                if m in ("ridge", "sparse"):
                    # Lambda is chosen once, by cross-validation over all pairs grouped by
                    # target frame, then held fixed while each pair is left out (as gp's
                    # hyperparameters are): a nested search per held-out pair would cost
                    # 100 cross-validations for a lambda that barely moves.
                    groups = np.array([hash(t) for t in data.target_ids])
                    options["lam"] = make_regressor(m, **options).fit(data.X(part), data.Y(part), groups=groups).lambda_
                pred[part] = leave_one_out(m, data.X(part), data.Y(part),
                                           data.source_ids, data.target_ids, **options).predictions
        ds = shapes(pred["upper"], pred["lower"]) - shapes(data.Y("upper"), data.Y("lower"))
        dt = textures(pred["texture"]) - textures(data.Y("texture"))
        out[method] = {
            "shape_rmse": float(np.sqrt((ds ** 2).sum(-1).mean())),
            "texture_rmse": float(np.sqrt((dt ** 2).mean())),
        }
        report(progress, k + 1, len(methods))
    return out


def cli_train(project, args):
    import sys
    import time

    from .progress import ProgressBar

    methods = list(MAPPING_METHODS) if args.method == "all" else [args.method]
    t0 = time.perf_counter()
    regs = train(project, methods, ProgressBar("training mappings"))
    print(f"trained {', '.join(regs)} on {len(load_pairs(project))} pairs in {time.perf_counter() - t0:.1f} s",
          file=sys.stderr)
    return {"methods": list(regs), "pairs": len(load_pairs(project)),
            "modes": {m: {p: [int(r.n_out), int(r.n_in)] for p, r in parts.items()} for m, parts in regs.items()}}


# ---------------------------------------------------------------------------- suggestions
_MODEL_CACHE: dict = {}


def cached_model(project, subject):
    """The subject's AAM, loaded once per file version (the GUI asks often)."""
    path = project.model_path(subject)
    if not path.exists():
        return None
    key = (str(path), path.stat().st_mtime_ns)
    aam = _MODEL_CACHE.get(key)
    if aam is None:
        # Keep memory flat: drop older versions of this file, and hold at most the
        # two subjects of one project (plus one spare) at a time.
        for k in [k for k in _MODEL_CACHE if k[0] == key[0]]:
            del _MODEL_CACHE[k]
        while len(_MODEL_CACHE) >= 3:
            del _MODEL_CACHE[next(iter(_MODEL_CACHE))]
        aam = _MODEL_CACHE[key] = load_model(project, subject)
    return aam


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
    from .detect import detect_face, place_shape
    from .fitting import get_fitter
    from .generic_shape import GENERIC_MEAN_SHAPE
    from .video import VideoReader

    project._check_frame(subject, clip, index)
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


# ---------------------------------------------------------------------------- tracking
def track_subject(project, subject, clips=None, algorithm=None, progress=None) -> dict:
    """Fit every frame of a subject's clips (all by default) and store the tracks.

    Annotated frames keep their annotations.  Each track also records the
    fitting speed (``fps``) so that ``evaluate`` can report it.

    Returns
    -------
    dict
        ``{clip: Track}``.
    """
    import time

    from .atomic import atomic_save_npz
    from .tracking import track_clip
    from .video import VideoReader

    aam = load_model(project, subject)
    algorithm = algorithm or project.settings.get("fit_algorithm", "sic")
    clips = clips or project.clip_names(subject)
    total = sum(project.clip(subject, c).n_frames for c in clips)
    done = 0
    out = {}
    for clip in clips:
        n = project.clip(subject, clip).n_frames

        def step(k, _n, base=done):
            report(progress, base + k, total)

        with VideoReader(project.clip_path(subject, clip)) as reader:
            t0 = time.perf_counter()
            track = track_clip(aam, reader, project.annotations(subject, clip), algorithm, step)
            dt = time.perf_counter() - t0
        arrays = track.to_arrays()
        arrays["fps"] = np.array(n / dt if dt > 0 else 0.0)
        atomic_save_npz(project.track_path(subject, clip), **arrays)
        out[clip] = track
        done += n
    return out


def cli_track(project, args):
    import sys

    from .progress import ProgressBar

    out = {}
    for subject in _subjects(project, args.subject):
        clips = [args.clip] if args.clip else None
        if args.clip:
            project.clip(subject, args.clip)
        tracks = track_subject(project, subject, clips, args.algorithm, ProgressBar(f"tracking {subject}"))
        lost = int(sum(t.lost.sum() for t in tracks.values()))
        frames = int(sum(t.n_frames for t in tracks.values()))
        print(f"tracked {subject}: {frames} frames in {len(tracks)} clips, {lost} lost", file=sys.stderr)
        out[subject] = {"clips": len(tracks), "frames": frames, "lost": lost}
    return {"subjects": out}


# ---------------------------------------------------------------------------- transfer
#: Methods a transfer can use: the trained mappings and the mean predictor.
TRANSFER_METHODS = MAPPING_METHODS + ("mean",)


def _frame_params_from_track(track: dict, i: int):
    from .model import FrameParams

    return FrameParams(u=track["u"][i], l=track["l"][i], t=track["t"][i], p=track["p"][i],
                       sim_full=track["sim_full"][i], sim_upper=track["sim_upper"][i],
                       sim_lower=track["sim_lower"][i])


def mean_mapping(project, data=None) -> dict:
    """The mean predictor's three regressors, fitted on the pairs (METHOD §7)."""
    from .mapping import make_regressor

    data = data or pair_data(project, source_aam=cached_model(project, project.source),
                             target_aam=cached_model(project, project.target))
    return {part: make_regressor("mean").fit(data.X(part), data.Y(part)) for part in PARTS}


def prepare_transfer(project, method="sparse", data=None):
    """A :class:`aamcore.transfer.Transfer` for the project's subjects and a mapping method."""
    from .errors import ModelError
    from .transfer import Transfer, lower_ratios

    if method not in TRANSFER_METHODS:
        raise ModelError(f"unknown method {method!r}; choose one of {', '.join(TRANSFER_METHODS)}")
    # Cached: evaluate prepares one transfer per method on the same two models.
    src = cached_model(project, project.source) or load_model(project, project.source)
    tgt = cached_model(project, project.target) or load_model(project, project.target)
    regs = mean_mapping(project, data) if method == "mean" else load_mapping(project, method)
    maps = {PARTS[part]: reg for part, reg in regs.items()}
    ratios = []
    for subject, aam in ((project.source, src), (project.target, tgt)):
        _, shapes = annotated_shapes(project, subject)
        ratios.append(float(np.mean(lower_ratios(aam, shapes))))
    # The geometric map carries the source's width itself: its lower-face factor stays isotropic.
    return Transfer(src, tgt, maps, ratios[0], ratios[1],
                    lower_scale="isotropic" if method == "theobald" else "vertical")


def annotated_shapes(project, subject):
    """``(frame_ids, shapes (N, 68, 2))`` of a subject's annotations (no decoding)."""
    ids = project.annotated_frames(subject)
    shapes = np.array([project.annotation(subject, c, i) for c, i in ids]).reshape(-1, 68, 2)
    return ids, shapes


def parse_onto(project, onto):
    """The target scene: ``(clip, index or None)``; default the target's first clip by name."""
    from .project import parse_frame_id

    if onto is None:
        clips = project.clip_names(project.target)
        return clips[0], None
    if ":" in str(onto):
        clip, index = parse_frame_id(onto)
        project._check_frame(project.target, clip, index)
        return clip, index
    project.clip(project.target, onto)
    return str(onto), None


def _landmarks_or_track(project, subject, clip, algorithm=None):
    """Every frame's landmarks of a clip, tracking it first if it has no track yet."""
    track = load_track(project, subject, clip)
    if track is None:
        track_subject(project, subject, [clip], algorithm)
        track = load_track(project, subject, clip)
    pts, _ = frame_landmarks(project, subject, clip, track)
    return track, pts


def _scene(project, onto):
    """Iterator of (image, points) of the target scene, or one (image, points) still."""
    from .video import VideoReader

    clip, index = parse_onto(project, onto)
    _, pts = _landmarks_or_track(project, project.target, clip)
    reader = VideoReader(project.clip_path(project.target, clip))
    if index is not None:
        return (reader[index], pts[index])

    def frames():
        with reader:
            for i, image in enumerate(reader.iter_frames()):
                yield image, pts[i]

    return frames()


@dataclass
class TransferFrame:
    """One previewed frame: the source, the result, and both shapes."""

    index: int
    source: np.ndarray
    result: np.ndarray
    source_points: np.ndarray
    result_points: np.ndarray


def transfer_frames(project, clip, onto=None, method="sparse", transfer=None):
    """Stream the transfer of a source clip, frame by frame (for the GUI preview).

    Yields
    ------
    TransferFrame
    """
    from .transfer import transfer_frames as stream
    from .video import VideoReader

    transfer = transfer or prepare_transfer(project, method)
    track, pts = _landmarks_or_track(project, project.source, clip)
    params = (_frame_params_from_track(track, i) for i in range(len(pts)))
    with VideoReader(project.clip_path(project.source, clip)) as reader:
        frames = reader.iter_frames()
        for i, res in enumerate(stream(transfer, params, _scene(project, onto))):
            yield TransferFrame(i, next(frames), res.image, pts[i], res.points)


def dynamics(project, clip, method="sparse", onto=None, transfer=None) -> dict:
    """Temporal dynamics of source and result for a clip (shapes only: no pixels).

    Returns
    -------
    dict
        ``source`` and ``result``: ``{"eye", "lip", "chin"}`` -> (N,) arrays;
        ``r``: ``{"eye_r", "lip_r", "chin_r"}``.
    """
    from .dynamics import correlations, signals
    from .transfer import lower_factor

    transfer = transfer or prepare_transfer(project, method)
    track, pts = _landmarks_or_track(project, project.source, clip)
    scene_clip, index = parse_onto(project, onto)
    _, scene_pts = _landmarks_or_track(project, project.target, scene_clip)
    n = len(pts)
    if index is not None:
        scene_pts = np.repeat(scene_pts[index][None], n, axis=0)
    elif len(scene_pts) < n:  # held on its last frame
        scene_pts = np.concatenate([scene_pts, np.repeat(scene_pts[-1:], n - len(scene_pts), axis=0)])
    result = np.empty((n, 68, 2))
    for i in range(n):  # per frame: two small regressions and a 3-point fit
        prm = _frame_params_from_track(track, i)
        f = lower_factor(prm, transfer.source_ratio, transfer.factor_range)
        result[i] = transfer.shape(prm.u, prm.l, f, transfer.scene_similarity(scene_pts[i]))
    return {"source": signals(pts), "result": signals(result), "r": correlations(pts, result),
            "result_points": result}


def transfer_clip(project, clip, out, onto=None, method="sparse", layout="target", landmarks=False,
                  progress=None, refit=False, algorithm="fast") -> dict:
    """Transfer a source clip onto the target scene and export an H.264 ``.mp4`` with its audio.

    Parameters
    ----------
    refit : bool
        Fit every source frame now (with ``algorithm``) instead of reading the stored
        track: what a new clip goes through; ``transfer_fps`` is measured this way.

    Returns
    -------
    dict
        ``path``, ``frames``, ``fps`` (source clip), ``seconds``, ``transfer_fps``.
    """
    import time

    from .render import transfer_video
    from .tracking import track_clip
    from .video import VideoReader

    info = project.clip(project.source, clip)
    out = Path(out)
    if out.suffix.lower() != ".mp4":
        raise AamError(f"{out}: the output must be an .mp4 file")
    transfer = prepare_transfer(project, method)
    scene = _scene(project, onto)
    t0 = time.perf_counter()
    if refit:
        with VideoReader(project.clip_path(project.source, clip)) as reader:
            track = track_clip(transfer.source, reader, project.annotations(project.source, clip), algorithm)
        pts = track.points
    else:
        _, pts = _landmarks_or_track(project, project.source, clip)
    with VideoReader(project.clip_path(project.source, clip)) as reader:
        n = transfer_video(transfer, reader.iter_frames(), iter(pts), scene, out, info.fps, layout=layout,
                           overlay=landmarks, audio_from=project.clip_path(project.source, clip),
                           progress=progress, total=info.n_frames)
    dt = time.perf_counter() - t0
    return {"path": str(out), "frames": int(n), "fps": info.fps, "seconds": round(dt, 3),
            "transfer_fps": round(n / dt, 2) if dt > 0 else None}


def cli_transfer(project, args):
    import sys

    from .progress import ProgressBar

    method = args.method or project.settings.get("default_method", "sparse")
    project.clip(project.source, args.clip)
    r = transfer_clip(project, args.clip, args.out, args.onto, method, args.layout, args.landmarks,
                      ProgressBar(f"transferring {args.clip}"))
    print(f"wrote {r['path']} ({r['frames']} frames at {r['fps']:g} fps, {r['transfer_fps']} frames/s)",
          file=sys.stderr)
    return r


# ---------------------------------------------------------------------------- measures
def fit_measures(project, subject):
    """Tracking accuracy against the reference landmarks (METHOD §7), or None without any.

    Only frames with a reference that are not annotations count (they did not
    build the model).
    """
    from .measures import nme

    errs, ids, fps, algos, n_frames = [], [], [], set(), 0
    for clip in project.clip_names(subject):
        ref = project.reference_landmarks(subject, clip)
        track = load_track(project, subject, clip)
        if track is None:
            continue
        keep = np.isfinite(ref).all(axis=(1, 2)) & ~track["annotated"].astype(bool)
        if keep.any():
            errs.append(nme(track["points"][keep], ref[keep]))
            ids += [(clip, int(i)) for i in np.flatnonzero(keep)]
        fps.append((float(track.get("fps", np.nan)), len(ref)))
        n_frames += len(ref)
        algos.add(str(track["algorithm"]))
    if not ids:
        return None
    e = np.concatenate(errs)
    worst = int(np.argmax(e))
    total_fps = sum(n for _, n in fps) / sum(n / f for f, n in fps if f > 0) if fps else None
    return {
        "frames": len(e), "nme_mean": float(e.mean()), "nme_median": float(np.median(e)),
        "nme_p95": float(np.percentile(e, 95)), "nme_max": float(e.max()),
        "worst_frame": f"{ids[worst][0]}:{ids[worst][1]}", "fps": round(float(total_fps), 2) if total_fps else None,
        "algorithm": "+".join(sorted(algos)),
    }


def trained_methods(project) -> list:
    """Mapping methods with a trained file, in display order."""
    return [m for m in MAPPING_METHODS if project.mapping_path(m).exists()]


def evaluate(project, progress=None, plots=None, transfer_speed=True) -> dict:
    """Every measure of METHOD §7 that the project's state allows (the ``evaluate --json`` object).

    Parameters
    ----------
    plots : path, optional
        Folder for PNG figures (mapping matrices, leave-one-out errors, dynamics).
    transfer_speed : bool
        Time a full transfer (fast fitter, synthesis, export) of the first unseen clip.
    """
    import tempfile

    out = {"subjects": {}}
    for subject in _subjects(project):
        entry = {"annotated_frames": len(project.annotated_frames(subject))}
        aam = cached_model(project, subject)
        entry["modes"] = aam.n_modes if aam is not None else None
        entry["fit"] = fit_measures(project, subject)
        out["subjects"][subject] = entry
    pairs = load_pairs(project)
    out["pairs"] = len(pairs)
    out["distinct_target_frames"] = len({p.target for p in pairs})
    methods = trained_methods(project)
    if not methods or len(pairs) < 3:
        return out
    data = pair_data(project, pairs, cached_model(project, project.source), cached_model(project, project.target))
    out["mapping"] = evaluate_mappings(project, methods, data=data)
    unseen = project.unseen_clips(project.source)
    plot_dir = Path(plots) if plots else None
    if plot_dir is not None:
        from . import plots as figs

        for m in methods:
            regs = load_mapping(project, m)
            figs.mapping_matrices({p: r.matrices()["W"] for p, r in regs.items() if "W" in r.matrices()},
                                  f"{m} mapping (source -> target parameters)", plot_dir / f"mapping_{m}.png")
        figs.loo_errors(out["mapping"], plot_dir / "loo_errors.png")
    if unseen:
        clip = unseen[0]
        default = project.settings.get("default_method", "sparse")
        default = default if default in methods else methods[-1]
        by = {}
        for m in methods + ["mean"]:
            d = dynamics(project, clip, m, transfer=prepare_transfer(project, m, data=data))
            by[m] = d["r"]
            if plot_dir is not None and m in (default, "mean"):
                from . import plots as figs

                figs.dynamics(d, f"{clip}: source and {m} result", plot_dir / f"dynamics_{m}.png")
        out["dynamics"] = {"clip": clip, "method": default, **by[default], "by_method": by}
        if transfer_speed:
            with tempfile.TemporaryDirectory() as tmp:
                r = transfer_clip(project, clip, Path(tmp) / "speed.mp4", method=default, refit=True, algorithm="fast")
            out["transfer_fps"] = r["transfer_fps"]
    return out


def cli_evaluate(project, args):
    return evaluate(project, plots=args.plots)


# ---------------------------------------------------------------------------- everything
def run(project, progress_factory=None, log=None) -> dict:
    """Every step with defaults: build, track, references, candidates, automatic pairs,
    train all methods, transfer every unseen source clip into ``exports/``.

    Parameters
    ----------
    progress_factory : callable, optional
        ``progress_factory(label) -> progress`` for each long step.
    log : callable, optional
        ``log(message)`` after each step.
    """
    import time

    bar = progress_factory or (lambda label: None)
    say = log or (lambda message: None)
    t_all = time.perf_counter()
    steps = {}

    def step(name, fn):
        t0 = time.perf_counter()
        result = fn()
        steps[name] = round(time.perf_counter() - t0, 2)
        say(f"{name}: done in {steps[name]:.1f} s")
        return result

    for subject in _subjects(project):
        step(f"build {subject}", lambda s=subject: build_subject(project, s, bar(f"building {s}")))
    for subject in _subjects(project):
        step(f"track {subject}", lambda s=subject: track_subject(project, s, progress=bar(f"tracking {s}")))
    for subject in _subjects(project):
        if project.reference_frame(subject) is None:
            project.set_reference_frame(subject, suggest_reference(project, subject))
    step("candidates", lambda: candidates(project, project.settings.get("delta"), project.settings.get("top_k", 5),
                                          bar("SSIM of expression images")))
    pairs = step("accept --auto", lambda: auto_accept(project, project.settings.get("auto_pairs", 100)))
    step("train", lambda: train(project, MAPPING_METHODS, bar("training mappings")))
    method = project.settings.get("default_method", "sparse")
    videos = []
    for clip in project.unseen_clips(project.source):
        # The dubbed target video, and source | result beside it for judging the transfer.
        for layout, suffix in (("target", ""), ("side-by-side", "_side-by-side")):
            out = project.exports_dir / f"{clip}_{method}{suffix}.mp4"
            r = step(f"transfer {clip} ({layout})", lambda c=clip, o=out, lay=layout: transfer_clip(
                project, c, o, method=method, layout=lay, progress=bar(f"transferring {c}")))
            videos.append(r["path"])
    return {"pairs": len(pairs), "videos": videos, "seconds": round(time.perf_counter() - t_all, 1), "steps": steps}


def cli_run(project, args):
    import sys

    from .progress import ProgressBar

    r = run(project, ProgressBar, lambda m: print(m, file=sys.stderr))
    for v in r["videos"]:
        print(f"video: {v}", file=sys.stderr)
    return r
