"""Compositing a synthesised face into a scene through its eroded, Gaussian-blurred mask
(METHOD.md §6, step 4): the plain blend, and the alpha that the scene blender
(:mod:`aamcore.transfer.blending`) blends through as well."""

from __future__ import annotations

import cv2
import numpy as np

__all__ = ["mask_alpha", "composite"]


def mask_alpha(coverage: np.ndarray, sigma: float, truncate: float = 2.5):
    """The blending alpha of :func:`composite` and the face's box ``(y0, y1, x0, x1)``.

    The coverage is eroded by ``r = ceil(truncate * sigma)`` (square element) and blurred by
    a Gaussian of ``sigma`` truncated at ``r``: exactly 0 on and outside the outline.  An
    empty coverage gives a zero alpha and an empty box.
    """
    H, W = coverage.shape
    alpha = np.zeros((H, W), np.float32)
    ys, xs = np.nonzero(coverage.any(1))[0], np.nonzero(coverage.any(0))[0]
    if len(ys) == 0:
        return alpha, (0, 0, 0, 0)
    y0, y1, x0, x1 = ys[0], ys[-1] + 1, xs[0], xs[-1] + 1
    r = max(int(np.ceil(truncate * sigma)), 1)
    k = 2 * r + 1
    # Pad so the blur near the crop's edge sees zeros, not reflected mask.
    padded = np.pad(coverage[y0:y1, x0:x1].astype(np.float32), r)
    m = cv2.erode(padded, np.ones((k, k), np.uint8), borderType=cv2.BORDER_CONSTANT, borderValue=0)
    a = np.asarray(cv2.GaussianBlur(m, (k, k), sigma, borderType=cv2.BORDER_CONSTANT))[r:-r, r:-r]
    # Round-off of the blur leaves ~1e-8 where the kernel ends and 1 - 1e-7 in the interior:
    # snap both, so outside is the scene and the interior the synthesis, exactly.
    a[a < 1e-6] = 0
    a[a > 1 - 1e-6] = 1
    alpha[y0:y1, x0:x1] = a
    return alpha, (int(y0), int(y1), int(x0), int(x1))


def composite(scene: np.ndarray, synth: np.ndarray, coverage: np.ndarray, sigma: float,
              truncate: float = 2.5):
    """Blend a synthesised face into a scene through its eroded, Gaussian-blurred mask.

    The mask is eroded by ``r = ceil(truncate * sigma)`` pixels (square element) and blurred
    by a Gaussian of ``sigma`` truncated at the same radius, so the blurred alpha is exactly 0
    on and outside the face outline: the output equals the scene there, bit for bit, and the
    synthetic pixels fade in over about ``2 r`` pixels inside the outline.

    Parameters
    ----------
    scene : (H, W, 3) uint8 ndarray
    synth : (H, W, 3) float ndarray
        Synthesised face (any values; clipped to 0-255), meaningful where ``coverage``.
    coverage : (H, W) bool ndarray
        Pixels the face covers.
    sigma : float
        Blur in pixels.

    Returns
    -------
    image : (H, W, 3) uint8 ndarray
    alpha : (H, W) float32 ndarray in [0, 1]
    """
    out = scene.copy()
    alpha, (y0, y1, x0, x1) = mask_alpha(coverage, sigma, truncate)
    if y1 <= y0:
        return out, alpha
    a = alpha[y0:y1, x0:x1]
    sc = scene[y0:y1, x0:x1].astype(np.float32)
    sy = np.clip(synth[y0:y1, x0:x1], 0, 255).astype(np.float32)
    blend = sc + a[..., None] * (sy - sc)
    out[y0:y1, x0:x1] = np.clip(np.rint(blend), 0, 255).astype(np.uint8)
    return out, alpha
