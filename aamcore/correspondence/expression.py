"""Distance vectors and Expression Images (METHOD.md §4, paper §4.1-4.2).

An Expression Image (EI) is a small grey picture drawn from a face's
normalised distance vector alone: two eyes, two brows and a mouth at fixed
places, whose openings and positions follow d̄.  Texture plays no part, so
two people with the same expression give the same EI, and SSIM between EIs
(``aamcore.correspondence.ssim``) measures how alike two expressions are.

Everything here is vectorised over any leading frame axes: ``points`` of
shape ``(..., 68, 2)`` give distance vectors ``(..., 6)`` and EIs
``(..., size, size)``.  Missing frames (NaN points) stay NaN all the way
through; callers drop them.

Image size
----------
METHOD.md asks for "a small grey image (e.g. 64x64)"; the default is 48 px.
SSIM's 11-px window makes the per-pair cost grow with the output pixels that
see a part (64 px: 2431 of 54x54; 48 px: 1361 of 38x38), so 48 px halves the
SSIM matrix's work.  Checked on the demo (s1's 6 training clips, 450 frames,
against s23's 2 clips, 150 frames; references from :func:`suggest_reference`),
comparing the SSIM matrix at each size with the one at 64 px:

====  ===========  ===========  =========  ==========  =============  ===========
size  Spearman,    Spearman,    top-5      same best   best match's   open mouths:
      all pairs    per row      overlap    match       64-px SSIM /   target d6
                   (mean)                              64-px optimum  quantile, median (min)
====  ===========  ===========  =========  ==========  =============  ===========
32    0.905        0.914        0.80       0.74        0.9965         0.84 (0.69)
40    0.951        0.947        0.82       0.79        0.9980         0.83 (0.69)
48    0.985        0.980        0.89       0.84        0.9988         0.83 (0.69)
56    0.997        0.995        0.92       0.89        0.9997         0.84 (0.78)
64    1            1            1          1           1              0.84 (0.78)
====  ===========  ===========  =========  ==========  =============  ===========

("open mouths": the source frames in s1's top 10% of d̄6; the quantile among
s23's frames of the d̄6 of each one's best match.)  At 48 px the best matches
agree with 64 px's expressions as closely: the mean |d̄(target) - d̄(source)|
of best matches is (0.083, 0.082, 0.043, 0.049, 0.027, 0.040) for d1..d6
against (0.079, 0.079, 0.039, 0.045, 0.030, 0.047) at 64 px, and the
correlation of source and matched d̄6 is 0.971 (64 px: 0.957).  32 px ranks
visibly differently (Spearman 0.905), so 48 is the smallest size kept.
"""

from __future__ import annotations

import numpy as np

from aamcore.errors import AamError
from aamcore.markup import IBUG68

__all__ = [
    "DISTANCE_NAMES",
    "normalise_shape",
    "distance_vector",
    "normalised_distances",
    "expression_image",
    "suggest_reference",
    "AGREEMENT_NAMES",
    "agreement_features",
]

#: Names of the six distances, in order (METHOD.md §4).
DISTANCE_NAMES = (
    "right_eye_opening",   # d1: points 37-41, 38-40 (the subject's right eye, image left)
    "left_eye_opening",    # d2: points 43-47, 44-46
    "right_brow_to_eye",   # d3: point 19 to the centre of 36-41
    "left_brow_to_eye",    # d4: point 24 to the centre of 42-47
    "mouth_width",         # d5: points 48-54
    "inner_mouth_opening", # d6: mean of 61-67, 62-66, 63-65
)

# Outer eye corners: the two points of the 68 that move least with expression
# (lids, brows and lips all move; the canthi are fixed to the skull), so a
# similarity defined by them removes head pose and distance to the camera
# without absorbing any of the expression we want to measure.  A Procrustes
# fit over all 68 points would not do: an opening mouth would shift and shrink
# the fitted frame and so change every distance.
_RIGHT_CORNER, _LEFT_CORNER = 36, 45


def normalise_shape(points) -> np.ndarray:
    """Similarity-normalise shapes into the inter-ocular frame.

    The outer eye corners (points 36 and 45) go to ``(-0.5, 0)`` and
    ``(0.5, 0)``: translation, in-plane rotation and scale are removed, the
    unit of length is the outer-eye-corner distance, and y still points down
    (no reflection).

    Parameters
    ----------
    points : array_like, shape (..., 68, 2)
        Landmarks ``(x, y)`` in pixels; NaN for missing frames.

    Returns
    -------
    ndarray, shape (..., 68, 2)
        The normalised shapes (float64).  Frames whose two eye corners
        coincide, or are NaN, come back all NaN.
    """
    p = _as_points(points)
    a = p[..., _RIGHT_CORNER, :]
    b = p[..., _LEFT_CORNER, :]
    centre = 0.5 * (a + b)
    v = b - a
    # Treat (x, y) as the complex number x + iy: the similarity that sends
    # v to (1, 0) is division by v, one vectorised operation for all frames.
    vc = v[..., 0] + 1j * v[..., 1]
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = np.where(np.abs(vc) > 0, 1.0 / vc, np.nan)
    z = (p[..., 0] - centre[..., None, 0]) + 1j * (p[..., 1] - centre[..., None, 1])
    z = z * inv[..., None]
    return np.stack([z.real, z.imag], axis=-1)


def distance_vector(points) -> np.ndarray:
    """The six distances of METHOD.md §4, on the similarity-normalised shape.

    Parameters
    ----------
    points : array_like, shape (..., 68, 2)
        Landmarks in pixels (any similarity frame: they are normalised first
        by :func:`normalise_shape`).

    Returns
    -------
    ndarray, shape (..., 6)
        ``d1, d2`` eye openings (mean of the two lid distances 37-41 & 38-40
        and 43-47 & 44-46); ``d3, d4`` brow middle (19, 24) to the centre
        (mean of the six points) of the eye below it; ``d5`` mouth width
        48-54; ``d6`` inner-mouth opening (mean of 61-67, 62-66, 63-65).
        In units of the outer-eye-corner distance; NaN for missing frames.
    """
    q = normalise_shape(points)

    def dist(i, j):
        return np.linalg.norm(q[..., i, :] - q[..., j, :], axis=-1)

    right_centre = q[..., 36:42, :].mean(axis=-2)
    left_centre = q[..., 42:48, :].mean(axis=-2)
    d = np.stack(
        [
            0.5 * (dist(37, 41) + dist(38, 40)),
            0.5 * (dist(43, 47) + dist(44, 46)),
            np.linalg.norm(q[..., 19, :] - right_centre, axis=-1),
            np.linalg.norm(q[..., 24, :] - left_centre, axis=-1),
            dist(48, 54),
            (dist(61, 67) + dist(62, 66) + dist(63, 65)) / 3.0,
        ],
        axis=-1,
    )
    return d


def normalised_distances(d, d_ref, *, min_ref: float = 1e-3) -> np.ndarray:
    """Eq. 8: divide each distance by the subject's reference distance.

    Parameters
    ----------
    d : array_like, shape (..., 6)
        Distance vectors of a subject's frames.
    d_ref : array_like, shape (6,)
        The distance vector of that subject's reference frame.
    min_ref : float
        Smallest acceptable reference distance (inter-ocular units).  A
        reference with a closed eye or a closed mouth would make the ratio
        explode, so it is refused rather than silently giving inf.

    Returns
    -------
    ndarray, shape (..., 6)
        ``d̄ = d / d_ref``.

    Raises
    ------
    AamError
        If ``d_ref`` is not a finite 6-vector, or one of its distances is
        below ``min_ref``.
    """
    d = np.asarray(d, dtype=np.float64)
    d_ref = np.asarray(d_ref, dtype=np.float64)
    if d.shape[-1:] != (6,) or d_ref.shape != (6,):
        raise AamError(
            f"distance vectors must end in 6 values and the reference be a 6-vector; "
            f"got {d.shape} and {d_ref.shape}"
        )
    bad = ~np.isfinite(d_ref) | (d_ref < min_ref)
    if bad.any():
        k = int(np.argmax(bad))
        raise AamError(
            f"the reference frame's d{k + 1} ({DISTANCE_NAMES[k]}) is {d_ref[k]:.4g}, "
            f"too small to normalise by (< {min_ref:g}): pick a reference frame with "
            f"open eyes and an open mouth"
        )
    return d / d_ref


# --- Expression Image layout -------------------------------------------------
# Positions are in unit image coordinates (0..1, x right, y down) so that the
# picture is the same at any size.  At d̄ = 1 (the reference expression) the
# parts have the proportions of a face in the inter-ocular frame; each d̄_i
# scales one opening or offset.  Sizes are chosen so that at 48 px (the
# default) every part is a few pixels tall (an eye at d̄ = 1 about 7 px, a
# brow 2.4 px), which SSIM's 11-px window can see.
_EYE_X = (0.28, 0.72)       # d1 drawn left (the subject's right eye, as in the image)
_EYE_Y = 0.36
_EYE_HALF_W = 0.12
_EYE_HALF_H = 0.045         # lid half-opening at d̄ = 1
_BROW_GAP = 0.20            # brow height above the eye centre at d̄ = 1
_BROW_HALF_W = 0.13
_MOUTH_X, _MOUTH_Y = 0.5, 0.74
_MOUTH_HALF_W = 0.22        # at d̄5 = 1
_MOUTH_HALF_H = 0.12        # inner-lip half-opening at d̄6 = 1
_STROKE = 0.025             # half-thickness of a closed eye / mouth and of a brow
_DBAR_MAX = 2.5             # keeps every part inside the picture


def _ellipse_sdf(x, y, a, b):
    """Approximate signed distance to an axis-aligned ellipse (negative inside).

    Inigo Quilez's first-order approximation ``k0 (k0 - 1) / k1``, with
    ``k0 = |p / r|`` and ``k1 = |p / r^2|``: exact on the axes and on the
    boundary to first order, smooth, and closed-form, so it broadcasts over
    frames; the exact distance needs a quartic per pixel, and a one-pixel
    anti-aliasing ramp does not need it.
    """
    k0 = np.sqrt((x / a) ** 2 + (y / b) ** 2)
    k1 = np.sqrt((x / a**2) ** 2 + (y / b**2) ** 2)
    with np.errstate(divide="ignore", invalid="ignore"):
        sd = np.where(k1 > 0, k0 * (k0 - 1.0) / k1, -np.minimum(a, b))
    return sd


def expression_image(dbar, size: int = 48) -> np.ndarray:
    """Draw Expression Images from normalised distance vectors.

    Bright parts (1) on a black ground (0): two eyes (filled ellipses whose
    height follows d̄1, d̄2), two brows (thin bars whose height above their
    eye follows d̄3, d̄4) and a mouth (a filled ellipse whose width follows
    d̄5 and height d̄6).  A closed eye or mouth is a thin bar, not nothing,
    so closed expressions still match each other.  Edges are anti-aliased
    by a one-pixel ramp of a signed-distance field, computed in numpy for
    all frames at once (cv2 would need a Python loop over frames).

    Parameters
    ----------
    dbar : array_like, shape (..., 6)
        Normalised distance vectors (Eq. 8; 1 = the reference expression).
        Values are clipped to ``[0, 2.5]`` so the parts stay in the picture.
    size : int
        Side of the square image in pixels (at least 16).  Default 48: see
        the module docstring (as discriminating as 64 px, 2x less SSIM work).

    Returns
    -------
    ndarray, shape (..., size, size)
        float64 images in ``[0, 1]``; all NaN where ``dbar`` has a NaN.
    """
    dbar = np.asarray(dbar, dtype=np.float64)
    if dbar.shape[-1:] != (6,):
        raise AamError(f"normalised distance vectors must end in 6 values; got shape {dbar.shape}")
    size = int(size)
    if size < 16:
        raise AamError(f"expression image size must be at least 16 pixels; got {size}")
    missing = np.isnan(dbar).any(axis=-1)
    d = np.clip(np.nan_to_num(dbar, nan=1.0), 0.0, _DBAR_MAX)
    lead = d.shape[:-1]
    # Pixel centres in unit coordinates; a trailing (size, size) grid
    # broadcast against per-frame parameters of shape (..., 1, 1).
    c = (np.arange(size) + 0.5) / size
    gx, gy = c[None, :], c[:, None]
    px = 1.0 / size
    par = [d[..., k][..., None, None] for k in range(6)]

    def coverage(sd):
        # Fraction of the pixel inside the shape for a straight edge, to first
        # order: a one-pixel linear ramp across the boundary.
        return np.clip(0.5 - sd / px, 0.0, 1.0)

    img = np.zeros(lead + (size, size))
    for side in (0, 1):  # a loop over the parts of the picture, not frames
        ex = _EYE_X[side]
        eye_h = _STROKE + _EYE_HALF_H * par[side]
        img = np.maximum(img, coverage(_ellipse_sdf(gx - ex, gy - _EYE_Y, _EYE_HALF_W, eye_h)))
        brow_y = _EYE_Y - _BROW_GAP * par[2 + side]
        img = np.maximum(
            img, coverage(_ellipse_sdf(gx - ex, gy - brow_y, _BROW_HALF_W, np.full_like(brow_y, _STROKE)))
        )
    mouth_w = _MOUTH_HALF_W * par[4]
    mouth_h = _STROKE + _MOUTH_HALF_H * par[5]
    # A mouth of zero width (d̄5 clipped to 0) has no extent: keep it a dot.
    mouth_w = np.maximum(mouth_w, _STROKE)
    img = np.maximum(img, coverage(_ellipse_sdf(gx - _MOUTH_X, gy - _MOUTH_Y, mouth_w, mouth_h)))
    if missing.any():
        img[missing] = np.nan
    return img


def suggest_reference(points) -> int:
    """Suggest a reference frame: the widest inner-lip opening with open eyes.

    Among the frames whose two eye openings (d1, d2) are both at least the
    subject's median, the one with the largest inner-lip opening d6 (if no
    frame qualifies, the widest d6 of all frames).

    Why the eye condition: d̄ divides *every* distance by the reference
    frame's, so the reference fixes the eyes' scale as much as the mouth's.
    The widest mouth is often a squint (on GRID s1 that frame's eye opening
    is ~0.05 inter-ocular units against a median of ~0.08), which would
    inflate every d̄1, d̄2 of the subject by ~1.5x (many clipped at 2.5) and
    spoil the matching of eyes between subjects.  Requiring eyes at least as
    open as usual keeps the reference a neutral-eyed open mouth, as the
    paper's reference images (§4.1) are.

    Why each subject's own widest opening, even when one subject opens the mouth
    far less than the other (wild d3: 0.12 eye-corner distances at most, d18: 0.45):
    choosing instead, for both, the frame nearest the smaller of the two widest
    openings (the same absolute opening) pairs the source's whole range with the
    target's first quarter, and the transfer's lip opening, measured by dlib on the
    export, follows the source less (wild d3 onto d18, sparse: r 0.88 -> 0.68, chin
    0.72 -> 0.60; tried 2026-12-25, ``benchmarks/transfer_quality.py``'s measure).

    Parameters
    ----------
    points : array_like, shape (N, 68, 2)
        A subject's frames (NaN for missing frames, which are skipped).

    Returns
    -------
    int
        Index of the suggested frame.

    Raises
    ------
    AamError
        If there is no frame with finite landmarks.
    """
    p = _as_points(points)
    if p.ndim != 3:
        raise AamError(f"suggest_reference needs frames of shape (N, 68, 2); got {p.shape}")
    d = distance_vector(p)
    ok = np.isfinite(d).all(axis=1)
    if not ok.any():
        raise AamError("no frame with valid landmarks to suggest a reference frame from")
    med = np.median(d[ok, :2], axis=0)
    eyes = ok & (d[:, 0] >= med[0]) & (d[:, 1] >= med[1])
    pool = eyes if eyes.any() else ok
    d6 = np.where(pool, d[:, 5], -np.inf)
    return int(np.argmax(d6))


#: What :func:`agreement_features` measures, in order.
AGREEMENT_NAMES = ("eye_opening", "lip_opening", "mouth_width", "chin_to_nose", "mouth_width_lower")


def agreement_features(points) -> np.ndarray:
    """Five expression measures on which automatic pairs can be asked to agree.

    On the similarity-normalised shape (:func:`normalise_shape`): eye opening (mean of the
    four lid distances 37-41, 38-40, 43-47, 44-46), inner-lip opening (mean of 61-67,
    62-66, 63-65), mouth width (48-54) and chin to nose tip (8-30), the signals by which
    a transfer is judged (``aamcore.transfer.dynamics``); and the mouth width in the
    lower-face model's own frame (48-54 over the centroid size of the lower-face points,
    ``IBUG68.lower``), which is what the lower-face map sees: its shapes are Procrustes-
    normalised on their own, so a jaw drop shrinks the same mouth in that frame.  The chin is not in the
    distance vector (and so not in the EI); it is here because a pair that agrees on the
    width but not on the jaw teaches the lower-face map the wrong jaw.

    Parameters
    ----------
    points : array_like, shape (..., 68, 2)

    Returns
    -------
    ndarray, shape (..., 5)
        In outer-eye-corner units (:data:`AGREEMENT_NAMES`); NaN for missing frames.
    """
    q = normalise_shape(points)
    lower = q[..., IBUG68.lower, :]

    def dist(i, j):
        return np.linalg.norm(q[..., i, :] - q[..., j, :], axis=-1)

    return np.stack(
        [
            (dist(37, 41) + dist(38, 40) + dist(43, 47) + dist(44, 46)) / 4.0,
            (dist(61, 67) + dist(62, 66) + dist(63, 65)) / 3.0,
            dist(48, 54),
            dist(8, 30),
            dist(48, 54) / np.sqrt(((lower - lower.mean(axis=-2, keepdims=True)) ** 2).sum(axis=(-2, -1))),
        ],
        axis=-1,
    )


def _as_points(points) -> np.ndarray:
    p = np.asarray(points, dtype=np.float64)
    if p.ndim < 2 or p.shape[-2:] != (68, 2):
        raise AamError(f"landmarks must have shape (..., 68, 2) (iBUG 68 markup); got {p.shape}")
    return p
