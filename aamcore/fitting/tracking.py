"""Tracking a clip: fit every frame, seeded by the previous one (METHOD §3).

- The first frame (unless annotated, or given ``initial_points``) is fitted from the
  nearest annotated frame's landmarks and from a face detection (OpenCV Haar cascade,
  box-to-shape mapping calibrated at build time), keeping the better fit.
- Later frames start from the previous frame's result carried into the new frame by
  optical flow (:func:`flow_predict`: pyramidal Lucas-Kanade of the landmarks with a
  forward-backward check, a robust similarity, phase correlation for large motion), or
  by a damped velocity (``motion="velocity"``, also the fallback when the flow fails).
- Annotated frames keep their annotations exactly (fitting never overwrites what a user
  placed); their parameters come from projecting the annotation, and they re-seed the
  tracking of the frames after them.
- Divergence: a fit whose residual rises well above what the model reaches on good fits
  (``error_factor`` times the recent good fits' median residual, or twice the training
  residual until there are recent fits), or whose shape leaves the model's plausible
  range, is re-initialised from a face detection and from the nearest annotated frame; the best
  of those fits is kept, and the frame is flagged ``lost`` if none passes the test.
  A lost frame still holds its best fit (never NaN), so a caller may show it.
- Backward pass: frames before an annotation are also tracked backwards from it; each
  keeps the better-scoring of its two fits, and a frame whose two fits (one from each
  neighbouring annotation) disagree by more than :data:`DISAGREE_NME` is flagged ``lost``.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, fields

import cv2
import numpy as np

from aamcore.errors import FileFormatError, ModelError
from aamcore.fitting.fitter import ALGORITHMS, GOOD_SCORE, Fitter, get_fitter
from aamcore.fitting.measures import OUTER_EYE_CORNERS
from aamcore.io.atomic import atomic_save_npz
from aamcore.io.npz import TRACK_SPEC, read_npz
from aamcore.model.aam import AAM, FrameParams
from aamcore.model.detect import detect_face, place_shape
from aamcore.progress import report
from aamcore.threads import single_threaded_blas

#: The model parameters a track holds for every frame: the fields of FrameParams, each
#: stacked over the frames as a Track field of the same name (and a file member).
PARAM_FIELDS = tuple(f.name for f in fields(FrameParams))


@dataclass
class Track:
    """Per-frame results of tracking one clip (N frames).

    Attributes
    ----------
    points : (N, 68, 2)
        Landmarks: the annotation on annotated frames, the fit elsewhere.
    u, l, t : (N, ku), (N, kl), (N, kt)
        Upper-face, lower-face shape parameters and colour texture parameters.
    p : (N, k)
        Full-face non-rigid shape parameters.
    sim_full, sim_upper, sim_lower : (N, 4)
        Global similarity ``(scale, rotation, tx, ty)`` of each shape model.
    fit_error : (N,)
        RMS grey residual (0-255) of the model at the frame's points, full resolution.
    lost : (N,) bool
        The fit failed the divergence test even after re-initialisation.
    annotated : (N,) bool
        The frame's points are a user annotation (kept exactly).
    algorithm : str
        Fitting algorithm used (``"sic"`` or ``"fast"``).
    """

    points: np.ndarray
    u: np.ndarray
    l: np.ndarray  # noqa: E741 - the paper's name
    t: np.ndarray
    p: np.ndarray
    sim_full: np.ndarray
    sim_upper: np.ndarray
    sim_lower: np.ndarray
    fit_error: np.ndarray
    lost: np.ndarray
    annotated: np.ndarray
    algorithm: str = "sic"
    #: Per-frame fit quality score (``FitResult.score``; 0 on annotated frames): a frame
    #: is ``lost`` when its best fit scores above the tracker's limit (1 by default).
    score: np.ndarray | None = None
    #: Fitting speed of the run that made the track, frames per second (``evaluate`` reports it).
    fps: float | None = None

    @property
    def n_frames(self) -> int:
        return len(self.points)

    def usable(self, index: int) -> bool:
        """Whether frame ``index`` has fitted points worth showing (in range, not lost, finite)."""
        if not 0 <= index < len(self.points):
            return False
        return not bool(self.lost[index]) and bool(np.isfinite(self.points[index]).all())

    def frame_params(self, i: int) -> FrameParams:
        """The model parameters of frame ``i``."""
        return FrameParams(**{k: getattr(self, k)[i] for k in PARAM_FIELDS})

    @classmethod
    def from_points(cls, points, lost=None, algorithm: str = "reference") -> Track:
        """A track of landmarks only (no model parameters): e.g. reference landmarks or
        another tool's fits standing in for aamcore's, for what shows and edits landmarks."""
        points = np.asarray(points, dtype=float)
        n = len(points)
        empty, sims = np.zeros((n, 0)), np.zeros((n, 4))
        return cls(points=points, u=empty, l=empty, t=empty, p=empty, sim_full=sims, sim_upper=sims.copy(),
                   sim_lower=sims.copy(), fit_error=np.zeros(n),
                   lost=np.zeros(n, bool) if lost is None else np.asarray(lost, bool),
                   annotated=np.zeros(n, bool), algorithm=algorithm)

    def save(self, path) -> None:
        """Write the track to ``path`` (``.npz``, atomically)."""
        atomic_save_npz(path, **self.to_arrays())

    @classmethod
    def load(cls, path, n_frames: int | None = None) -> Track:
        """Read a track written by :meth:`save` (FileFormatError if it is not one, or
        does not have ``n_frames`` frames when that is given)."""
        # The safe reader: no pickle, member names, dtypes and shapes (all members of one
        # length, ``n_frames`` when given) checked before anything is allocated.
        arrays = read_npz(path, TRACK_SPEC, sizes=None if n_frames is None else {"n": int(n_frames)})
        try:
            track = cls.from_arrays(arrays)
        except (ModelError, ValueError, TypeError) as e:
            raise FileFormatError(path, f"not a readable track ({e})") from None
        return track

    def to_arrays(self) -> dict:
        """Arrays for ``atomic_save_npz`` (``algorithm`` as a 0-d string array)."""
        a = {f.name: getattr(self, f.name) for f in fields(self)
             if f.name not in ("algorithm", "fps") and getattr(self, f.name) is not None}
        a["algorithm"] = np.array(self.algorithm)
        if self.fps is not None:
            a["fps"] = np.array(self.fps)
        return a

    @classmethod
    def from_arrays(cls, arrays) -> Track:
        """Inverse of :meth:`to_arrays` (accepts an ``np.load`` result)."""
        try:
            kw: dict = {f.name: np.asarray(arrays[f.name]) for f in fields(cls)
                  if f.name not in ("algorithm", "score", "fps")}
            if "score" in arrays:
                kw["score"] = np.asarray(arrays["score"])
            if "fps" in arrays:
                kw["fps"] = float(arrays["fps"])
            kw["algorithm"] = str(arrays["algorithm"])
        except KeyError as e:
            raise ModelError(f"track data lacks {e.args[0]!r}") from None
        kw["lost"] = kw["lost"].astype(bool)
        kw["annotated"] = kw["annotated"].astype(bool)
        return cls(**kw)


# --------------------------------------------------------------------------- motion
#: Ways to predict a frame's starting shape from the previous one (``track_clip(motion=)``).
MOTIONS = ("flow", "velocity")

#: Frames before an annotation tracked backwards from it (``track_clip(backward=...)``):
#: half the gap of the every-10th-frame protocol, with room; their images are held in
#: memory (30 HD frames: 83 MB).
BACKWARD_FRAMES = 30
#: ... and at most this many bytes of them: 30 frames of 1080p are 187 MB, of 4K 746 MB
#: (a 4K clip then holds 10).
BACKWARD_BYTES = 256 * 2**20

#: A backward fit within this many pixels (every point) of the forward fit agrees with it.
AGREE_PX = 0.5
#: A frame whose forward and backward fits (each seeded by a user annotation) lie more than
#: this far apart (mean point distance over the outer-eye-corner distance, the NME's unit)
#: is flagged ``lost``: at least one of the two is half that far off, and the score cannot
#: tell which (d12 frame 91: the two fits score 0.71 and 0.73, one 0.11 off, the other
#: 0.03).  Half of it is the wild benchmark's p95 target.
DISAGREE_NME = 0.05
#: Optical flow: the face is tracked on a crop scaled so that its RMS radius is at most
#: this many pixels (LK's accuracy does not need more; an HD face costs the same).
#: Measured on d12 (flow of the reference landmarks to the next frame): radius 60, 21 px
#: windows, 3 levels and 40 extra corners predict no better (NME 0.0209) at 6.6 ms CPU
#: per frame than this setting at 2.9 ms.
FLOW_RADIUS = 40.0
#: Forward-backward error (crop pixels) above which a point's flow is not trusted.
FLOW_FB_MAX = 1.0
_LK_WIN, _LK_LEVELS = (15, 15), 2
_LK_CRITERIA = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 20, 0.03)


def _grey_crop(image: np.ndarray, x0: int, y0: int, x1: int, y1: int, f: float) -> np.ndarray:
    crop = image[y0:y1, x0:x1]  # a view: OpenCV reads the frame's rows in place
    g = np.ascontiguousarray(crop) if crop.ndim == 2 else cv2.cvtColor(crop, cv2.COLOR_RGB2GRAY)
    if f < 1.0:
        g = cv2.resize(g, (max(int(round(g.shape[1] * f)), 8), max(int(round(g.shape[0] * f)), 8)),
                       interpolation=cv2.INTER_AREA)
    return g


def _phase_shift(g0: np.ndarray, g1: np.ndarray) -> np.ndarray:
    """Global translation from ``g0`` to ``g1`` (pixels) by phase correlation; 0 if unsure."""
    key = g0.shape[::-1]
    win = _HANN.get(key)
    if win is None:
        if len(_HANN) > 8:
            _HANN.clear()
        win = _HANN[key] = cv2.createHanningWindow(key, cv2.CV_32F)
    (dx, dy), response = cv2.phaseCorrelate(g0.astype(np.float32), g1.astype(np.float32), win)
    if not (np.isfinite(dx) and np.isfinite(dy)) or response < 0.05:
        return np.zeros(2, np.float32)
    return np.array([dx, dy], np.float32)


_HANN: dict = {}


def flow_predict(prev_image: np.ndarray, image: np.ndarray, points: np.ndarray):
    """The previous frame's shape carried into ``image`` by pyramidal Lucas-Kanade flow.

    The 68 landmarks are tracked forward and back
    (``cv2.calcOpticalFlowPyrLK``, on a crop around the face scaled so that its RMS radius
    is at most :data:`FLOW_RADIUS` px); points whose forward-backward error exceeds
    :data:`FLOW_FB_MAX` are dropped, and a similarity is fitted to the rest by least
    median of squares (``cv2.estimateAffinePartial2D``, LMEDS).

    Returns
    -------
    (68, 2) ndarray or None
        ``points`` moved by that similarity, or None when fewer than 8 points survive
        (flat or vanished face).
    inliers : float
        Fraction of tracked points that survived (0 when None).
    """
    pts = np.asarray(points, dtype=np.float64)
    h, w = image.shape[:2]
    c = pts.mean(0)
    r = float(np.sqrt(((pts - c) ** 2).sum(1).mean()))
    if not (np.isfinite(r) and r > 2):
        return None, 0.0
    lo = np.floor(pts.min(0) - 1.2 * r).astype(int)
    hi = np.ceil(pts.max(0) + 1.2 * r).astype(int)
    x0, y0 = max(lo[0], 0), max(lo[1], 0)
    x1, y1 = min(hi[0], w), min(hi[1], h)
    if x1 - x0 < 16 or y1 - y0 < 16:
        return None, 0.0
    f = min(1.0, FLOW_RADIUS / r)
    g0 = _grey_crop(prev_image, x0, y0, x1, y1, f)
    g1 = _grey_crop(image, x0, y0, x1, y1, f)
    p0 = ((pts - [x0, y0]) * f).astype(np.float32)
    # A large motion (head shaking: up to 0.7 eye distances per frame) is beyond LK's
    # pyramid: its global translation, from phase correlation of the two crops (Hann
    # window: the face, not the static background, dominates), is LK's initial flow.
    shift = _phase_shift(g0, g1)
    guess = (p0 + shift).astype(np.float32)
    p1, st1, _ = cv2.calcOpticalFlowPyrLK(g0, g1, p0, guess, winSize=_LK_WIN, maxLevel=_LK_LEVELS,
                                          criteria=_LK_CRITERIA, flags=cv2.OPTFLOW_USE_INITIAL_FLOW)
    if p1 is None:
        return None, 0.0
    back = (p1 - shift).astype(np.float32)
    pb, st2, _ = cv2.calcOpticalFlowPyrLK(g1, g0, p1, back, winSize=_LK_WIN, maxLevel=_LK_LEVELS,
                                          criteria=_LK_CRITERIA, flags=cv2.OPTFLOW_USE_INITIAL_FLOW)
    fb = np.linalg.norm(pb - p0, axis=1)
    ok = (st1.ravel() == 1) & (st2.ravel() == 1) & (fb < FLOW_FB_MAX) & np.isfinite(p1).all(1)
    if ok.sum() < 8:
        return None, 0.0
    M, _ = cv2.estimateAffinePartial2D(p0[ok], p1[ok], method=cv2.LMEDS)
    if M is None or not np.isfinite(M).all():
        return None, 0.0
    q = (pts - [x0, y0]) * f
    q = q @ M[:, :2].T + M[:, 2]
    return q / f + [x0, y0], float(ok.mean())


def _nearest(keys: np.ndarray, i: int):
    if len(keys) == 0:
        return None
    return int(keys[np.abs(keys - i).argmin()])


def track_clip(aam: AAM, frames, annotations=None, algorithm: str = "sic", progress=None, *,
               fitter: Fitter | None = None, initial_points=None,
               score_limit: float = GOOD_SCORE, motion: str = "flow",
               backward: int = BACKWARD_FRAMES) -> Track:
    """Fit every frame of a clip.

    Parameters
    ----------
    aam : AAM
        The subject's model.
    frames : sequence of (H, W, 3) uint8 RGB ndarray
        The clip's frames (a list, an array or a ``VideoReader``: anything with ``len``
        and integer indexing, read in order).
    annotations : dict of int to (68, 2) array, optional
        Annotated frames (frame index -> points): kept exactly, and used to seed.
    algorithm : {"sic", "fast"}
    progress : callable, optional
        ``progress(done, total)`` after each frame; may raise ``Cancelled``.
    fitter : Fitter, optional
        A prepared fitter (its ``algorithm`` wins); one is made (and cached) otherwise.
    initial_points : (68, 2) array, optional
        Start of the first frame's fit (e.g. a rough shape a user dragged onto the face),
        instead of the nearest annotation or a face detection.
    score_limit : float
        A fit is trusted while its ``FitResult.score`` (residual against the model's
        leave-one-out residual, shape distance in sigma) is at most this.  An untrusted fit
        is retried from the previous frame without motion prediction, then from a face
        detection, the last good frame and the nearest annotation; the best-scoring fit is
        kept, and the frame is flagged ``lost`` if even that one is untrusted.
    motion : {"flow", "velocity"}
        How a frame's starting shape is predicted from the previous frame's fit:
        ``"flow"`` carries it by Lucas-Kanade optical flow (:func:`flow_predict`; the
        damped velocity when the flow fails), ``"velocity"`` shifts it by half the last
        frame's motion.
    backward : int
        Up to this many frames before each annotated frame are also tracked backwards
        from that annotation, and each keeps whichever of its two fits scores better
        (0: forward only); a frame whose two fits disagree by more than
        :data:`DISAGREE_NME` is flagged ``lost``.  The pass stops where it agrees with a
        forward fit whose chain is unbroken since the previous annotation (no retry or
        re-initialisation on the way).  Fewer for large frames: the frames are held in
        memory, at most :data:`BACKWARD_BYTES` of them.

    Returns
    -------
    Track
    """
    if algorithm not in ALGORITHMS:
        raise ModelError(f"unknown fitting algorithm {algorithm!r}; use one of {', '.join(ALGORITHMS)}")
    if motion not in MOTIONS:
        raise ModelError(f"unknown motion model {motion!r}; use one of {', '.join(MOTIONS)}")
    fitter = fitter if fitter is not None else get_fitter(aam, algorithm)
    n = len(frames)
    if n == 0:
        raise ModelError("cannot track an empty clip")
    ann = {}
    for k, v in (annotations or {}).items():
        k = int(k)
        v = np.asarray(v, dtype=np.float64)
        if not 0 <= k < n:
            raise ModelError(f"annotation for frame {k} is outside the clip (0..{n - 1})")
        if v.shape != aam.full.mean.shape or not np.isfinite(v).all():
            raise ModelError(f"annotation of frame {k} must be a finite {aam.full.mean.shape} array")
        ann[k] = v
    keys = np.array(sorted(ann), dtype=int)
    if initial_points is not None:
        initial_points = np.asarray(initial_points, dtype=np.float64)
        if initial_points.shape != aam.full.mean.shape or not np.isfinite(initial_points).all():
            raise ModelError(f"initial points must be a finite {aam.full.mean.shape} array")
    out: dict[str, list] = {k: [] for k in ("points", *PARAM_FIELDS, "fit_error", "lost", "annotated", "score")}
    prev = initial_points
    prev_img = None
    velocity = np.zeros(2)
    last_good = None

    def bad(r):
        return not (r.score <= score_limit)

    def fallback_inits(img, i):
        inits = []
        box = detect_face(img)
        if box is not None:
            inits.append(place_shape(aam.full.mean, box, aam.box_calibration))
        if last_good is not None:
            inits.append(last_good)
        j = _nearest(keys, i)
        if j is not None:
            inits.append(ann[j])
        if not inits:  # no face found, no annotation: the mean shape in the middle
            h, w = img.shape[:2]
            inits.append(aam.full.mean - aam.full.mean.mean(0) + [w / 2, h / 2])
        return inits

    def record(i, img, pts, err, score, lost, replace=False):
        fp = aam.project_frame(img, pts)
        row = [(k, getattr(fp, k)) for k in PARAM_FIELDS] + [
            ("points", pts), ("fit_error", err), ("lost", lost), ("annotated", i in ann), ("score", score)]
        for k, v in row:
            if replace:
                out[k][i] = v
            else:
                out[k].append(v)

    def refine_backwards(k, image, recent):
        """Track the buffered frames before annotation ``k`` (its frame ``image``) backwards from it.

        Fast head motion (d12 moves up to a third of an eye distance per frame) makes a
        forward fit drift between annotations; seen from the next annotation the same
        frames are often easy.  Each frame keeps the better-scoring of its two fits; the
        pass ends where the backward fit meets the forward one (nothing left to gain),
        or where it fails.
        """
        prev_b, prev_img_b = ann[k], image
        for j, img_j in reversed(recent):
            start = None
            if motion == "flow":
                start, _ = flow_predict(prev_img_b, img_j, prev_b)
            r = fitter.fit(img_j, prev_b if start is None else start)
            if bad(r):
                break
            fwd = out["points"][j]
            # Two fits from two annotations that disagree: keep the better-scoring one, and
            # flag the frame when they are too far apart for either to be trusted.
            split = _disagreement(r.points, fwd) > DISAGREE_NME
            if r.score < out["score"][j]:
                record(j, img_j, r.points, r.error, r.score, split, replace=True)
            elif split:
                out["lost"][j] = True
            # Agreement ends the pass only where the forward chain is unbroken since the last
            # annotation: after a retried or re-initialised forward fit, agreement says
            # nothing about the frames before it (d12: the forward fit recovers at frame
            # 93, the backward one agrees from 99 on, 91-92 stay 0.11 off).
            if np.abs(r.points - fwd).max() < AGREE_PX and chained[j]:
                break
            prev_b, prev_img_b = r.points, img_j

    # Per frame: every fit since the last annotation (this one included) was the first try
    # from the previous frame's (no retry, no re-initialisation).
    chained: list[bool] = []
    # The last ``backward`` fitted frames (index, image) since an annotation, for refine_backwards.
    recent: deque | None = None
    with single_threaded_blas():
        for i in range(n):
            img = np.asarray(frames[i])
            if recent is None:
                recent = deque(maxlen=max(1, min(backward, BACKWARD_BYTES // max(img.nbytes, 1))))
            lost = False
            if i in ann:
                if backward > 0 and recent:
                    refine_backwards(i, img, recent)
                recent.clear()
                pts = ann[i]
                err = _residual(fitter, img, pts)
                score = 0.0
                seeded = True
            else:
                if prev is not None:
                    # Prediction of the start: optical flow of the previous frame's shape
                    # or a damped constant velocity of its centre (fast head motion:
                    # d12 moves up to half an eye distance per frame).
                    start = None
                    if motion == "flow" and prev_img is not None:
                        start, _ = flow_predict(prev_img, img, prev)
                    if start is None:
                        start = prev + velocity
                    tried = [fitter.fit(img, start)]
                    retry = prev + velocity if motion == "flow" else prev
                    if bad(tried[0]) and np.abs(retry - start).max() > 0.5:
                        tried.append(fitter.fit(img, retry))
                    if all(bad(r) for r in tried):
                        tried += [fitter.fit(img, s) for s in fallback_inits(img, i)]
                else:
                    tried = [fitter.fit(img, s) for s in fallback_inits(img, i)]
                best = min(tried, key=lambda r: r.score)
                # Retried or re-initialised: this frame's fit does not vouch for its predecessors.
                seeded = best is tried[0] and prev is not None
                lost = bad(best)
                pts, err, score = best.points, best.error, best.score
            record(i, img, pts, err, score, lost)
            chained.append(i in ann or (seeded and i > 0 and chained[i - 1]))
            if i not in ann and backward > 0:
                recent.append((i, img))
            # A lost frame does not seed the next one: it is re-initialised instead.
            prev_img = img
            if lost:
                prev, velocity = None, np.zeros(2)
            else:
                if prev is not None:
                    v = pts.mean(0) - prev.mean(0)
                    velocity = 0.5 * v if i not in ann else np.zeros(2)
                prev = last_good = pts
            report(progress, i + 1, n)

    arr = {k: np.asarray(v) for k, v in out.items()}
    arr["lost"] = arr["lost"].astype(bool)
    arr["annotated"] = arr["annotated"].astype(bool)
    return Track(algorithm=fitter.algorithm, **arr)  # type: ignore[arg-type]


def _disagreement(a: np.ndarray, b: np.ndarray) -> float:
    """Mean point distance between two shapes over their outer-eye-corner distance (NME units)."""
    i, k = OUTER_EYE_CORNERS
    iod = 0.5 * (np.linalg.norm(a[i] - a[k]) + np.linalg.norm(b[i] - b[k]))
    return float(np.linalg.norm(a - b, axis=1).mean() / max(iod, 1e-9))


def _residual(fitter: Fitter, image: np.ndarray, points: np.ndarray) -> float:
    """RMS grey residual of the model at ``points`` (full resolution), without fitting."""
    return fitter.residual(image, points)
