"""Transfer (METHOD §6): a source clip's expressions onto the target, as a preview
stream, as dynamics, or exported to a video."""

from __future__ import annotations

import os
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from aamcore.errors import AamError, ModelError
from aamcore.fitting.tracking import track_clip
from aamcore.io.video.reader import sample_aspect_ratio, variable_frame_times
from aamcore.mapping.base import PARTS
from aamcore.project.project import parse_frame_id
from aamcore.project.store import cached_model, load_mapping, load_model, load_track
from aamcore.steps.landmarks import annotated_shapes, frame_landmarks, open_clip
from aamcore.steps.mappings import MAPPING_METHODS, fit_mapping, pair_data, trained_methods
from aamcore.transfer import synthesis
from aamcore.transfer.dynamics import correlations, pearson, signal_ranges, signals
from aamcore.transfer.pose import lower_factor, lower_ratios
from aamcore.transfer.render import transfer_video

#: Methods a transfer can use: the trained mappings and the mean predictor.
TRANSFER_METHODS = MAPPING_METHODS + ("mean",)

#: A transfer is refused when more than this fraction of the source clip's frames, or of
#: the scene frames it uses, have no usable landmarks (lost and not annotated): the output
#: would be the scene with a held or mean face for most of its length ("wrote 75 frames"
#: with 75 of 75 lost, issue 15).  ``allow_lost=True`` (``--allow-lost``) goes on anyway.
MAX_LOST_FRACTION = 0.5


#: The target's annotated frames must span at least this fraction of the source's range of
#: a :data:`COVERAGE_SIGNALS` signal, or :func:`expression_coverage` warns: a
#: person-specific model shows only what its training frames show.
COVERAGE_WARN = 0.25
#: Signal -> (what the target must do, what the result then lacks, the footage to add).
COVERAGE_SIGNALS = {
    "lip": ("opens the mouth", "the result's mouth will barely open", "where the mouth opens (speech)"),
    "eye": ("closes the eyes", "its blinks will be shallow", "with blinks"),
    "width": ("widens and rounds the mouth", "the result's mouth will barely widen or round",
              "where the mouth widens and rounds (smiles, 'oo' and 'ee')"),
}


def expression_coverage(project, clip: str | None = None, *, source_points=None) -> dict:
    """How much of the source's expression range the target's model can show.

    The target's range is that of its annotated frames (what its model is built from:
    a person-specific AAM cannot open a mouth it never saw open); the source's, that of
    every frame of source clip ``clip`` (the one about to be transferred), or of all its
    clips when None (annotations over tracks; its annotations alone where no clip is
    tracked).  Measured with :func:`aamcore.transfer.dynamics.signal_ranges` (5th
    to 95th percentile, outer-eye-corner units).  ``source_points``: clip ``clip``'s
    landmarks when the caller has read them already (:func:`tracked_landmarks`).

    Returns
    -------
    dict
        ``source`` and ``target``: signal -> ``[low, high]``; ``ratio``: signal -> the
        target's range over the source's (NaN when the source's is 0 or unknown);
        ``warnings``: one sentence per :data:`COVERAGE_SIGNALS` signal whose ratio is
        below :data:`COVERAGE_WARN`, naming what to add.
    """
    src, tgt = project.source, project.target
    if source_points is not None:
        tracked = [np.asarray(source_points)]
    else:
        tracks = {c: load_track(project, src, c) for c in ([clip] if clip else sorted(project.clip_names(src)))}
        tracked = [frame_landmarks(project, src, c, t)[0] for c, t in tracks.items() if t is not None]
    src_pts = np.concatenate(tracked) if tracked else annotated_shapes(project, src)[1]
    tgt_pts = annotated_shapes(project, tgt)[1]
    out: dict = {"source": {}, "target": {}, "ratio": {}, "warnings": []}
    if not len(src_pts) or not len(tgt_pts):
        return out
    a, b = signal_ranges(src_pts), signal_ranges(tgt_pts)
    for k in a:
        out["source"][k], out["target"][k] = [round(v, 4) for v in a[k]], [round(v, 4) for v in b[k]]
        span = a[k][1] - a[k][0]
        out["ratio"][k] = round((b[k][1] - b[k][0]) / span, 3) if span > 1e-9 else float("nan")
    for k, (does, lacks, add) in COVERAGE_SIGNALS.items():
        r = out["ratio"][k]
        if np.isfinite(r) and r < COVERAGE_WARN:
            (s0, s1), (t0, t1) = a[k], b[k]
            out["warnings"].append(
                f"{tgt} {does} over {r:.0%} of the range {src} does ({k} {t0:.3f}-{t1:.3f} against "
                f"{s0:.3f}-{s1:.3f}): its model shows only what its annotated frames show, so {lacks}. "
                f"Add {tgt} footage {add}, annotate a few of those frames and rebuild.")
    return out


class MostlyLostError(AamError):
    """The source clip or the target scene of a transfer is mostly lost."""


def check_lost(subject, clip, lost, role, allow_lost=False) -> int:
    """Refuse a clip of which more than :data:`MAX_LOST_FRACTION` of the frames are lost.

    Parameters
    ----------
    subject, clip : str
        Named in the message.
    lost : (N,) bool array
        Frames without usable landmarks.
    role : str
        ``"source clip"`` or ``"scene"`` (named in the message).
    allow_lost : bool
        Only count; never refuse.

    Returns
    -------
    int
        How many frames are lost.

    Raises
    ------
    MostlyLostError
        One line naming the clip and how many of its frames were lost.
    """
    lost = np.asarray(lost, dtype=bool)
    n, k = int(lost.size), int(lost.sum())
    if n and k > MAX_LOST_FRACTION * n and not allow_lost:
        raise MostlyLostError(
            f"{subject}/{clip}: {k} of {n} frames of the {role} are lost (no face tracked; more than "
            f"{MAX_LOST_FRACTION:.0%}), so the transfer would show a held or mean face; check the clip and "
            "its track, or pass --allow-lost to transfer anyway")
    return k


def transfer_methods(project) -> list:
    """Methods a transfer can use now: the trained mappings, then ``mean`` (the baseline,
    fitted on the pairs when used) once there are pairs to fit it on."""
    have = trained_methods(project)
    if have and project.pairs_path().exists():
        have.append("mean")
    return have


def mean_mapping(project, data=None) -> dict:
    """The mean predictor's three regressors, fitted on the pairs (METHOD §7)."""
    data = data or pair_data(project, source_aam=cached_model(project, project.source),
                             target_aam=cached_model(project, project.target))
    return fit_mapping("mean", data)


def _models(project):
    # Cached: evaluate prepares one transfer per method on the same two models.
    src = cached_model(project, project.source) or load_model(project, project.source)
    tgt = cached_model(project, project.target) or load_model(project, project.target)
    return src, tgt


def lower_face_ratios(project) -> tuple:
    """Mean lower-face scale ratio of the source's and of the target's training shapes (METHOD §6).

    Kept in the model when it is built (``AAM.lower_ratio_mean``); a model file written
    before that gets it from the subject's annotations (every ``.pts`` file read: 0.36 s
    on the demo, on every transfer).
    """
    ratios = []
    for subject, aam in zip((project.source, project.target), _models(project), strict=True):
        if aam.lower_ratio_mean is not None:
            ratios.append(float(aam.lower_ratio_mean))
            continue
        _, shapes = annotated_shapes(project, subject)
        ratios.append(float(np.mean(lower_ratios(aam, shapes))))
    return ratios[0], ratios[1]


def default_mouth_width(method: str, target=None) -> str:
    """The Transfer's ``mouth_width`` for a method when none is asked for.

    ``"geometric"`` for the learnt maps (ridge, sparse, gp): the automatic pairs carry
    the lip opening but little of the mouth width, so the source's width deviation is
    carried over geometrically (docs/TRANSFER.md, "Where the mouth width is lost").
    ``"mapped"`` for ``theobald`` (already a geometric map of the whole shape) and for
    the ``mean`` predictor (a baseline that must not move with the source but by its
    lower-face scale).  ``"mapped"`` too when the ``target`` AAM widens its mouth only by
    moving its whole lower face (:func:`~aamcore.transfer.synthesis.width_holding_cost`
    above :data:`GEOMETRIC_MAX_COST`): onto wild d12 (cost 20) the geometric width put
    the face outline a median 0.34 eye distances from the scene's, the mapped one 0.11.
    """
    if method in ("theobald", "mean"):
        return "mapped"
    if target is not None and synthesis.width_holding_cost(target) > GEOMETRIC_MAX_COST:
        return "mapped"
    return "geometric"


#: :func:`default_mouth_width` leaves the width as mapped above this holding cost (the
#: demo's s23: 1.9, wild d18: 1.2, d0: 1.0; wild d12 with 19 annotations: 20).
GEOMETRIC_MAX_COST = 5.0


def eye_opening_for(project, method: str) -> str:
    """The eyes a transfer with ``method`` makes by default: the project's ``eye_opening``
    setting, except for the ``mean`` baseline, which must not move with the source (as
    its mouth width, :func:`default_mouth_width`)."""
    return "mapped" if method == "mean" else project.settings.get("eye_opening", "mapped")


def prepare_transfer(project, method="sparse", data=None, ratios=None, mouth_width=None, eye_opening=None):
    """A :class:`aamcore.transfer.synthesis.Transfer` for the project's subjects and a mapping method.

    ``data`` (:func:`~aamcore.steps.mappings.pair_data`) and ``ratios``
    (:func:`lower_face_ratios`) are computed when not given.  ``mouth_width``: the
    Transfer's; None is :func:`default_mouth_width` (``"geometric"`` for the learnt
    maps, where the target can widen its mouth alone; ``"mapped"`` keeps the mapped lower
    face as it is).  ``eye_opening``: the Transfer's; None is :func:`eye_opening_for`.
    """
    if method not in TRANSFER_METHODS:
        raise ModelError(f"unknown method {method!r}; choose one of {', '.join(TRANSFER_METHODS)}")
    src, tgt = _models(project)
    regs = mean_mapping(project, data) if method == "mean" else load_mapping(project, method)
    maps = {PARTS[part]: reg for part, reg in regs.items()}
    source_ratio, target_ratio = ratios or lower_face_ratios(project)
    mouth_width = default_mouth_width(method, tgt) if mouth_width is None else mouth_width
    eye_opening = eye_opening_for(project, method) if eye_opening is None else eye_opening
    # The geometric map carries the source's width itself: its lower-face factor stays isotropic.
    return synthesis.Transfer(src, tgt, maps, source_ratio, target_ratio,
                              lower_scale="isotropic" if method == "theobald" else "vertical",
                              mouth_width=mouth_width, eye_opening=eye_opening)


def parse_onto(project, onto):
    """The target scene: ``(clip, index or None)``; default the target's first clip by name."""
    if onto is None:
        clips = project.clip_names(project.target)
        return clips[0], None
    if ":" in str(onto):
        clip, index = parse_frame_id(onto)
        project.check_frame(project.target, clip, index)
        return clip, index
    project.clip(project.target, onto)
    return str(onto), None


def tracked_landmarks(project, subject, clip):
    """A clip's track and every frame's landmarks (annotations over the track).

    A clip without a track is an error naming it (tracking is a step of its own:
    nothing here tracks behind the caller's back).
    """
    track = load_track(project, subject, clip)
    if track is None:
        raise AamError(f"{subject}/{clip} is not tracked yet; run 'aamcore track --subject {subject} "
                       f"--clip {clip}' (or Track in the GUI) first")
    pts, _ = frame_landmarks(project, subject, clip, track)
    return track, pts


def _check_given(project, clip, onto, source, scene) -> None:
    """Refuse landmarks handed in (``source=``, ``scene=``) that are not those of ``clip``
    and ``onto``: a caller's slip would otherwise transfer onto, or warn about, the wrong
    scene without a word."""
    if scene is not None and tuple(scene[:2]) != parse_onto(project, onto):
        raise AamError(f"the scene landmarks given are those of {scene[0]!r} (frame {scene[1]}), "
                       f"not of the scene {onto!r}")
    if source is not None and len(source[1]) != (n := project.clip(project.source, clip).n_frames):
        raise AamError(f"the landmarks given for {project.source}/{clip} have {len(source[1])} frames, "
                       f"the clip {n}")


def scene_landmarks(project, onto):
    """``(clip, index or None, landmarks of every frame)`` of the target scene ``onto``."""
    clip, index = parse_onto(project, onto)
    _, pts = tracked_landmarks(project, project.target, clip)
    return clip, index, pts


def _scene(project, scene):
    """Iterator of (image, points) of the scene (:func:`scene_landmarks`), or one (image, points) still."""
    clip, index, pts = scene
    if index is not None:
        with open_clip(project, project.target, clip) as still:
            return (still[index], pts[index])
    reader = open_clip(project, project.target, clip)
    pts = synthesis.bridge_gaps(pts)  # a lost scene frame: between its good neighbours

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
    transfer = transfer or prepare_transfer(project, method)
    track, pts = tracked_landmarks(project, project.source, clip)
    params = (track.frame_params(i) for i in range(len(pts)))
    with open_clip(project, project.source, clip) as reader:
        frames = reader.iter_frames()
        scene = _scene(project, scene_landmarks(project, onto))
        for i, res in enumerate(synthesis.transfer_frames(transfer, params, scene)):
            yield TransferFrame(i, next(frames), res.image, pts[i], res.points)


def dynamics(project, clip, method="sparse", onto=None, transfer=None, *, source=None, scene=None) -> dict:
    """Temporal dynamics of source and result for a clip (shapes only: no pixels).

    ``source`` (``(track, landmarks)``, :func:`tracked_landmarks`) and ``scene``
    (:func:`scene_landmarks` of ``onto``) are read when not given: a caller that goes
    on to :func:`transfer_clip` reads them once for both.

    Returns
    -------
    dict
        ``source`` and ``result``: ``{"eye", "lip", "chin", "width"}`` -> (N,) arrays
        (``width``: mouth width 48-54, where rounding shows);
        ``r``: ``{"eye_r", "lip_r", "chin_r"}`` (what ``evaluate`` reports);
        ``width_r``: the mouth width's.
    """
    transfer = transfer or prepare_transfer(project, method)
    _check_given(project, clip, onto, source, scene)
    track, pts = source or tracked_landmarks(project, project.source, clip)
    scene_clip, index, scene_pts = scene or scene_landmarks(project, onto)
    n = len(pts)
    if index is not None:
        scene_pts = np.repeat(scene_pts[index][None], n, axis=0)
    else:
        scene_pts = synthesis.bridge_gaps(scene_pts)  # as the export does (_scene)
        if len(scene_pts) < n:  # held on its last frame
            scene_pts = np.concatenate([scene_pts, np.repeat(scene_pts[-1:], n - len(scene_pts), axis=0)])
    result = np.full((n, 68, 2), np.nan)
    # As the exported video does (transfer_frames): a lost source frame repeats the last
    # good one's parameters and a lost scene frame takes the landmarks interpolated between
    # its good neighbours (the last good head pose after the last); before the first good
    # one there is no result (NaN, a gap in the plots).
    prm = sim = None
    for i in range(n):  # per frame: two small regressions and a 3-point fit
        if np.isfinite(pts[i]).all():
            prm = track.frame_params(i)
        if np.isfinite(scene_pts[i]).all():
            sim = transfer.scene_similarity(scene_pts[i])
        if prm is None or sim is None:
            continue
        f = lower_factor(prm, transfer.source_ratio, transfer.factor_range)
        result[i] = transfer.shape(prm.u, prm.l, f, sim)
    src, res = (_plotted_signals(x) for x in (pts, result))
    return {"source": src, "result": res, "r": correlations(pts, result),
            "width_r": pearson(src["width"], res["width"]), "result_points": result,
            "outline": outline_mismatch(result, scene_pts[:n]), "scene_clip": scene_clip}


#: :func:`outline_warnings` warns when the synthesised face outline is more than this many
#: outer-eye-corner distances from the scene's own (demo and steady wild targets: median
#: 0.05, p95 0.07; onto the hand-held, head-shaking wild d12: median 0.32-0.34) ...
OUTLINE_WARN = 0.2
#: ... on more than this fraction of the frames.
OUTLINE_WARN_FRACTION = 0.1


def outline_mismatch(result_points, scene_points) -> np.ndarray:
    """Per frame, the largest distance between the result's face outline (iBUG 0-16) and
    the scene frame's own, in the scene's outer-eye-corner distances (NaN without both).

    A person-specific model places the mapped shape with the scene's similarity only; a
    head that turns or tilts out of the image plane in the scene keeps an outline the
    mapped shape does not have, and the scene warp then stretches the background and hair
    into the cheek to meet it. This measures that, from shapes alone.
    """
    res, sc = np.asarray(result_points, dtype=np.float64), np.asarray(scene_points, dtype=np.float64)
    iod = np.linalg.norm(sc[:, 45] - sc[:, 36], axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.linalg.norm(res[:, :17] - sc[:, :17], axis=2).max(axis=1) / iod


def outline_warnings(project, d, onto=None) -> list:
    """A sentence when :func:`dynamics` ``d`` shows the result's outline away from the
    scene's (:data:`OUTLINE_WARN`) on more than :data:`OUTLINE_WARN_FRACTION` of the frames.

    No still frame is suggested: onto wild d12's reference frame the outline was as far
    off (median 0.38) as onto its moving clip, so the cause is not only the scene's pose.
    """
    m = np.asarray(d["outline"], dtype=np.float64)
    m = m[np.isfinite(m)]
    if not len(m) or np.mean(m > OUTLINE_WARN) <= OUTLINE_WARN_FRACTION:
        return []
    where = f"{project.target}/{onto}" if onto and ":" in str(onto) else f"{project.target}/{d['scene_clip']}"
    return [f"The synthesised face's outline is more than {OUTLINE_WARN:g} eye-corner distances from "
            f"the scene's own on {np.mean(m > OUTLINE_WARN):.0%} of the frames of {where} (median "
            f"{np.median(m):.2f}), and the scene is stretched around the jaw to meet it (torn cheeks): "
            f"the target's head turns or tilts there, its jaw drops further than the result's, or its "
            f"model and pairs come from few frames. "
            f"Check the preview with landmarks; annotate more {project.target} frames in those poses "
            f"and rebuild, or transfer onto a steadier clip."]


def _plotted_signals(points) -> dict:
    """The three signals of METHOD §7 and the mouth width (issue 17: rounding is lost first)."""
    s = signals(points, extra=True)
    return {k: s[k] for k in ("eye", "lip", "chin", "width")}


def _lost(pts) -> np.ndarray:
    """Frames without usable landmarks (NaN: lost and not annotated, see frame_landmarks)."""
    return ~np.isfinite(np.asarray(pts).reshape(len(pts), -1)).all(axis=1)


def check_scene(project, scene, n_frames, allow_lost=False) -> int:
    """Refuse a target scene (:func:`scene_landmarks`) whose frames used by an ``n_frames``
    transfer are mostly lost (a still frame: that frame lost); returns how many of them are lost."""
    clip, index, pts = scene
    if index is not None:
        return check_lost(project.target, f"{clip} (frame {index})", _lost(pts[index:index + 1]), "scene",
                          allow_lost)
    return check_lost(project.target, clip, _lost(pts[:n_frames]), "scene", allow_lost)


def transfer_clip(project, clip, out, onto=None, method="sparse", layout="target", landmarks=False,
                  progress=None, refit=False, algorithm="fast", transfer=None, *, allow_lost=False,
                  overwrite=True, source=None, scene=None) -> dict:
    """Transfer a source clip onto the target scene and export an H.264 ``.mp4`` with its audio.

    Parameters
    ----------
    refit : bool
        Fit every source frame now (with ``algorithm``) instead of reading the stored
        track: what a new clip goes through; ``transfer_fps`` is measured this way.

    transfer : Transfer, optional
        Prepared by :func:`prepare_transfer` for ``method`` (prepared here when not given).
    allow_lost : bool
        Transfer even when more than :data:`MAX_LOST_FRACTION` of the source clip's frames
        or of the scene's are lost (refused by default: :class:`MostlyLostError`).
    overwrite : bool
        Replace an existing ``out`` (the CLI passes ``--overwrite``, False by default;
        the GUI's save dialog asks the user itself).
    source, scene : optional
        The source clip's ``(track, landmarks)`` (:func:`tracked_landmarks`; not used
        with ``refit``) and the scene's landmarks (:func:`scene_landmarks` of ``onto``),
        when the caller has read them already; read here when None.

    Returns
    -------
    dict
        ``path``, ``frames``, ``fps`` (source clip), ``seconds``, ``transfer_fps``,
        ``lost`` (source frames without landmarks), ``scene_lost`` and
        ``variable_frame_rate`` (the source's frames were written at their own times,
        :func:`aamcore.io.video.reader.variable_frame_times`).
    """
    info = project.clip(project.source, clip)
    out = Path(out)
    if out.suffix.lower() != ".mp4":
        raise AamError(f"{out}: the output must be an .mp4 file")
    if out.is_dir():
        raise AamError(f"{out}: is a folder; give the output file's name, e.g. {out / (clip + '.mp4')}")
    if not overwrite and os.path.lexists(out):
        raise AamError(f"{out}: exists already; pass --overwrite to replace it, or choose another name")
    project.check_output_path(out, "transfer output")
    _check_given(project, clip, onto, None if refit else source, scene)
    # Checked before the (slow) preparation: a mostly lost scene or source is refused at once.
    # The scene's landmarks are read once: for this check and for the transfer itself.
    scene_marks = scene or scene_landmarks(project, onto)
    scene_lost = check_scene(project, scene_marks, info.n_frames, allow_lost)
    if not refit:
        _, pts = source or tracked_landmarks(project, project.source, clip)
        lost = check_lost(project.source, clip, _lost(pts), "source clip", allow_lost)
    transfer = transfer or prepare_transfer(project, method)
    scene = _scene(project, scene_marks)
    t0 = time.perf_counter()
    if refit:
        with open_clip(project, project.source, clip) as reader:
            track = track_clip(transfer.source, reader, project.annotations(project.source, clip), algorithm)
        # A lost frame is never transferred as if it were good: NaN makes transfer_frames
        # hold the last good frame's parameters (as the stored-track path does).
        pts = np.where(track.lost[:, None, None], np.nan, track.points)
        lost = check_lost(project.source, clip, _lost(pts), "source clip", allow_lost)
    with open_clip(project, project.source, clip) as reader:
        # A phone's variable frame rate: each frame at the source's own time, in sync with
        # its audio (a constant-rate clip keeps its constant rate).
        times = variable_frame_times(reader)
        n = transfer_video(transfer, reader.iter_frames(), iter(pts), scene, out, info.fps, layout=layout,
                           overlay=landmarks, audio_from=project.clip_path(project.source, clip),
                           progress=progress, total=info.n_frames, times=times,
                           # The result is the scene's picture: its pixels' shape too (anamorphic DV, HDV).
                           sample_aspect_ratio=sample_aspect_ratio(project.clip_path(project.target, scene_marks[0])))
    dt = time.perf_counter() - t0
    return {"path": str(out), "frames": int(n), "fps": info.fps, "seconds": round(dt, 3),
            "transfer_fps": round(n / dt, 2) if dt > 0 else None, "lost": lost, "scene_lost": scene_lost,
            "variable_frame_rate": times is not None}
