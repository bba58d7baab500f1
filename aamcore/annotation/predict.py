"""Predicting a frame's points before the user corrects them (no model needed).

Two predictions for a subject without a usable model:

- :func:`carry_points`: the points of an annotated frame carried into another frame of
  the same clip by pyramidal Lucas-Kanade flow (``cv2.calcOpticalFlowPyrLK``).  The rigid
  part (a similarity, robust: :func:`aamcore.fitting.tracking.flow_predict`) moves every
  point; points whose own flow is confirmed forward and back then follow it, so that a
  mouth that opened between the frames opens in the prediction too.
- :func:`place_mean`: the mean of the subject's own annotations (Procrustes-aligned)
  placed in a face detection; better than the generic face once one frame is annotated.
"""

from __future__ import annotations

import cv2
import numpy as np

from aamcore.fitting.tracking import flow_predict
from aamcore.model.detect import DEFAULT_CALIBRATION, place_shape
from aamcore.model.generic_shape import GENERIC_MEAN_SHAPE
from aamcore.model.shape import align_similarity, apply_similarity

#: Crop scale and LK settings of the non-rigid pass: the face at an RMS radius of about
#: 60 px (finer than the tracker's 40: a lip moves a few pixels only) and 21 px windows.
CARRY_RADIUS = 60.0
_WIN, _LEVELS = (21, 21), 3
_CRITERIA = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 30, 0.01)
#: Forward-backward error (crop px) a point's own flow must stay within to be used.
FB_MAX = 0.7
#: A point's own flow is used only within this fraction of the RMS radius of the rigid
#: prediction (a larger non-rigid jump is more often a wrong match than a real motion).
MAX_NONRIGID = 0.15


def _grey(image: np.ndarray) -> np.ndarray:
    return image if image.ndim == 2 else cv2.cvtColor(np.ascontiguousarray(image), cv2.COLOR_RGB2GRAY)


def carry_points(src_image: np.ndarray, dst_image: np.ndarray, points: np.ndarray, nonrigid: bool = True,
                 min_inliers: float = 0.0):
    """Carry ``points`` of ``src_image`` into ``dst_image`` by optical flow.

    Parameters
    ----------
    src_image, dst_image : (H, W, 3) uint8 RGB ndarray
        Two frames of one clip (any distance apart; the rigid step handles motions beyond
        LK's pyramid by phase correlation).
    points : (68, 2) ndarray
        Landmarks of ``src_image``.
    nonrigid : bool
        Let points with a confirmed flow of their own follow it (else the similarity only).
    min_inliers : float
        Fail (None) when fewer than this fraction of the points are tracked forward and
        back by the rigid step: between two clips (another take of the same person and
        camera) the flow is only trusted when most of the face matches.

    Returns
    -------
    (68, 2) ndarray or None
        The carried points; None when the flow fails (a vanished or flat face).
    """
    pts = np.asarray(points, dtype=np.float64)
    rigid, inliers = flow_predict(src_image, dst_image, pts)
    if rigid is None or inliers < min_inliers:
        return None
    if not nonrigid:
        return rigid
    h, w = dst_image.shape[:2]
    r = float(np.sqrt(((pts - pts.mean(0)) ** 2).sum(1).mean()))
    lo = np.floor(np.minimum(pts.min(0), rigid.min(0)) - 0.5 * r).astype(int)
    hi = np.ceil(np.maximum(pts.max(0), rigid.max(0)) + 0.5 * r).astype(int)
    x0, y0 = max(lo[0], 0), max(lo[1], 0)
    x1, y1 = min(hi[0], w), min(hi[1], h)
    if x1 - x0 < 16 or y1 - y0 < 16:
        return rigid
    f = min(1.0, CARRY_RADIUS / max(r, 1e-6))
    size = (max(int(round((x1 - x0) * f)), 8), max(int(round((y1 - y0) * f)), 8))
    g0 = cv2.resize(_grey(src_image[y0:y1, x0:x1]), size, interpolation=cv2.INTER_AREA)
    g1 = cv2.resize(_grey(dst_image[y0:y1, x0:x1]), size, interpolation=cv2.INTER_AREA)
    p0 = ((pts - [x0, y0]) * f).astype(np.float32)
    guess = ((rigid - [x0, y0]) * f).astype(np.float32)
    p1, st1, _ = cv2.calcOpticalFlowPyrLK(g0, g1, p0, guess.copy(), winSize=_WIN, maxLevel=_LEVELS,
                                          criteria=_CRITERIA, flags=cv2.OPTFLOW_USE_INITIAL_FLOW)
    if p1 is None:
        return rigid
    pb, st2, _ = cv2.calcOpticalFlowPyrLK(g1, g0, p1, p0.copy(), winSize=_WIN, maxLevel=_LEVELS,
                                          criteria=_CRITERIA, flags=cv2.OPTFLOW_USE_INITIAL_FLOW)
    fb = np.linalg.norm(pb - p0, axis=1)
    jump = np.linalg.norm(p1 - guess, axis=1) / f
    ok = ((st1.ravel() == 1) & (st2.ravel() == 1) & (fb < FB_MAX) & np.isfinite(p1).all(1)
          & (jump < MAX_NONRIGID * r))
    out = rigid.copy()
    out[ok] = p1[ok].astype(np.float64) / f + [x0, y0]
    return out


def subject_mean(shapes: np.ndarray) -> np.ndarray:
    """Procrustes mean of a subject's annotated shapes (unit RMS radius, centred).

    One pass of alignment onto the first shape, then onto the mean: enough for the
    few, similar shapes of one person.
    """
    shapes = np.asarray(shapes, dtype=np.float64).reshape(-1, 68, 2)
    ref = shapes[0] - shapes[0].mean(0)
    for _ in range(2):
        ref = ref / np.sqrt((ref**2).sum(1).mean())
        aligned = []
        for s in shapes:
            sc, a, tx, ty = align_similarity(s, ref)
            aligned.append(apply_similarity(s, (sc, a, tx, ty)))
        ref = np.mean(aligned, axis=0)
        ref = ref - ref.mean(0)
    return ref / np.sqrt((ref**2).sum(1).mean())


def place_mean(box, shapes=None, calibration=None) -> np.ndarray:
    """A mean face in a detection box: the subject's own mean when ``shapes`` (its
    annotations) are given, else the generic one (today's Suggest)."""
    mean = GENERIC_MEAN_SHAPE if shapes is None or len(shapes) == 0 else subject_mean(shapes)
    return place_shape(mean, box, DEFAULT_CALIBRATION if calibration is None else calibration)
