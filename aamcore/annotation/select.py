"""Diverse frames to annotate: farthest-point sampling or k-means on face-crop features.

A subject with no model needs a handful of annotated frames that span its poses and
expressions (a model built from five near-identical frames cannot fit the others).  Each
candidate frame is described by its face crop (the detection box, grown to take in the
chin), scaled to a small grey patch and standardised (lighting gain and bias drop out);
the patches are reduced by PCA, then either the frames farthest from everything chosen so
far are taken (``"fps"``: the extremes first) or the medoids of k-means clusters
(``"kmeans"``: typical frames of each cluster, no single blurred outlier).  Both are
deterministic for a given ``seed``.
"""

from __future__ import annotations

import cv2
import numpy as np

from aamcore.errors import AamError
from aamcore.model.detect import detect_face

#: Side of the square grey patch a face crop is reduced to.
PATCH = 24
#: PCA dimensions kept for the distances (enough for pose and mouth opening; the rest is noise).
PCA_DIMS = 16
METHODS = ("kmeans", "fps")


def face_box_track(boxes: list) -> np.ndarray:
    """Fill the frames without a detection from the nearest detected frame.

    Parameters
    ----------
    boxes : list of (4,) tuple or None
        A detection per frame.

    Returns
    -------
    (N, 4) ndarray
        A box per frame; NaN rows when no frame of the clip has a detection.
    """
    n = len(boxes)
    out = np.full((n, 4), np.nan)
    have = np.array([b is not None for b in boxes], bool)
    if not have.any():
        return out
    idx = np.flatnonzero(have)
    out[idx] = np.array([boxes[i] for i in idx], dtype=np.float64)
    # nearest detected frame for every frame (vectorised over the clip)
    near = idx[np.abs(np.arange(n)[:, None] - idx[None, :]).argmin(1)]
    return out[near]


def detect_box(image: np.ndarray, max_side: int = 320):
    """The largest face of ``image``, detected on a copy scaled to at most ``max_side`` px
    (the Haar cascade's cost grows with the area; the box needs no more precision)."""
    h, w = image.shape[:2]
    f = min(1.0, max_side / max(h, w))
    small = image if f >= 1.0 else cv2.resize(np.ascontiguousarray(image), (int(w * f), int(h * f)),
                                              interpolation=cv2.INTER_AREA)
    box = detect_face(small)
    return None if box is None else tuple(v / f for v in box)


def crop_feature(image: np.ndarray, box) -> np.ndarray:
    """The standardised ``PATCH x PATCH`` grey patch of a face box, as a vector.

    The box is grown by 10 % to the sides and 25 % downwards: a Haar box stops above the
    chin, and the jaw and mouth are what varies most while talking.
    """
    left, top, right, bottom = (float(v) for v in box)
    w, h = right - left, bottom - top
    x0, x1 = left - 0.1 * w, right + 0.1 * w
    y0, y1 = top, bottom + 0.25 * h
    # An affine map of the grown box onto the patch (cv2 fills outside the image with the
    # border pixels, so a face at the edge still gives a full patch).
    sx, sy = PATCH / (x1 - x0), PATCH / (y1 - y0)
    m = np.array([[sx, 0, -x0 * sx], [0, sy, -y0 * sy]])
    grey = image if image.ndim == 2 else cv2.cvtColor(np.ascontiguousarray(image), cv2.COLOR_RGB2GRAY)
    # Blur before the strong reduction, else the patch aliases (INTER_AREA is not available
    # to warpAffine).
    k = max(1, int(round(0.5 * (x1 - x0) / PATCH))) * 2 + 1
    grey = cv2.GaussianBlur(grey, (k, k), 0)
    patch = cv2.warpAffine(grey, m, (PATCH, PATCH), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    v = patch.astype(np.float64).ravel()
    return (v - v.mean()) / max(v.std(), 1e-6)


def _reduce(features: np.ndarray, dims: int = PCA_DIMS) -> np.ndarray:
    x = features - features.mean(0)
    # SVD of the centred data: the principal axes; sign fixed so the result is deterministic
    u, s, _ = np.linalg.svd(x, full_matrices=False)
    k = min(dims, len(s))
    sign = np.sign(u[np.abs(u[:, :k]).argmax(0), np.arange(k)])
    return u[:, :k] * s[:k] * sign


def farthest_points(x: np.ndarray, k: int, start=None, chosen=()) -> list:
    """Farthest-point sampling: each pick maximises its distance to every earlier pick.

    Parameters
    ----------
    x : (N, d) ndarray
    k : int
        Picks to make.
    start : int, optional
        First pick when ``chosen`` is empty (default: the point nearest the mean, a typical
        frame, so that the second pick is an extreme and not two extremes first).
    chosen : sequence of int
        Already chosen points (e.g. annotated frames): new picks keep away from them.

    Returns
    -------
    list of int
    """
    n = len(x)
    chosen = [int(c) for c in chosen]
    picks: list = []
    if not chosen:
        s = int(((x - x.mean(0)) ** 2).sum(1).argmin()) if start is None else int(start)
        picks.append(s)
    d = np.full(n, np.inf)
    for c in chosen + picks:
        d = np.minimum(d, ((x - x[c]) ** 2).sum(1))
    while len(picks) < min(k, n - len(chosen)):
        j = int(d.argmax())
        if not d[j] > 0:
            break
        picks.append(j)
        d = np.minimum(d, ((x - x[j]) ** 2).sum(1))
    return picks[:k]


def _apart(positions, gap: int, i: int, taken) -> bool:
    """Row ``i`` is more than ``gap`` frames from every row in ``taken`` (``positions``:
    a frame's place in its clip, clips far apart)."""
    if positions is None or gap <= 0 or not taken:
        return True
    return bool(np.min(np.abs(positions[list(taken)] - positions[i])) > gap)


def kmeans_medoids(x: np.ndarray, k: int, seed: int = 0, iters: int = 30, chosen=(),
                   positions=None, gap: int = 0) -> list:
    """Medoids of k-means clusters (k-means++ start, Lloyd iterations, fixed seed).

    Clusters that already hold a ``chosen`` point get no new pick, so that re-suggesting
    after some annotations adds frames of what is still missing.  With ``positions``
    ((N,) frame numbers, clips apart by more than ``gap``) a cluster's pick is its member
    nearest the centre that lies more than ``gap`` frames from the chosen points and the
    earlier picks (if it has one): two neighbouring frames teach the model about as much
    as one, and tracking carries one to the other.

    Returns
    -------
    list of int
        One frame per cluster (its member nearest the centre), largest cluster first.
    """
    n = len(x)
    chosen = [int(c) for c in chosen]
    k_all = min(n, k + len(chosen))
    rng = np.random.default_rng(seed)
    centres = [x[int(rng.integers(n))]]
    for _ in range(1, k_all):
        d = np.min([((x - c) ** 2).sum(1) for c in centres], axis=0)
        p = d / d.sum() if d.sum() > 0 else np.full(n, 1.0 / n)
        centres.append(x[int(rng.choice(n, p=p))])
    c = np.array(centres)
    for _ in range(iters):
        lab = ((x[:, None, :] - c[None]) ** 2).sum(-1).argmin(1)
        new = np.array([x[lab == j].mean(0) if (lab == j).any() else c[j] for j in range(len(c))])
        if np.allclose(new, c):
            break
        c = new
    lab = ((x[:, None, :] - c[None]) ** 2).sum(-1).argmin(1)
    taken = set(lab[chosen].tolist()) if chosen else set()
    if positions is not None:
        positions = np.asarray(positions, dtype=np.float64)
    out: list = []
    for j in np.argsort(-np.bincount(lab, minlength=len(c)), kind="stable"):
        if j in taken or not (lab == j).any():
            continue
        members = np.flatnonzero(lab == j)
        order = members[np.argsort(((x[members] - c[j]) ** 2).sum(1), kind="stable")]
        near = [int(m) for m in order if _apart(positions, gap, int(m), chosen + out)]
        out.append(near[0] if near else int(order[0]))
    return out[:k]


def select_frames(features: np.ndarray, k: int, method: str = "kmeans", seed: int = 0, chosen=(),
                  positions=None, gap: int = 0) -> list:
    """``k`` diverse rows of ``features`` (one row per candidate frame).

    Parameters
    ----------
    features : (N, d) ndarray
        E.g. :func:`crop_feature` of every candidate frame.
    k : int
    method : {"kmeans", "fps"}
    seed : int
        k-means' seed (``fps`` is deterministic without one).
    chosen : sequence of int
        Rows already annotated: the picks complement them.
    positions : (N,) array, optional
        Each row's frame number (clips kept more than ``gap`` apart): k-means picks keep
        more than ``gap`` frames from the chosen rows and from each other where their
        cluster allows (:func:`kmeans_medoids`).
    gap : int

    Returns
    -------
    list of int
        Row indices, in the order to annotate them.
    """
    if method not in METHODS:
        raise AamError(f"unknown frame-selection method {method!r}; use one of {', '.join(METHODS)}")
    if k < 1:
        raise AamError(f"number of frames to suggest must be at least 1, got {k}")
    features = np.asarray(features, dtype=np.float64)
    if len(features) == 0:
        return []
    x = _reduce(features)
    if method == "fps":
        return farthest_points(x, k, chosen=chosen)
    return kmeans_medoids(x, k, seed=seed, chosen=list(chosen), positions=positions, gap=gap)
