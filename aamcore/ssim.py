"""SSIM between every pair of two image stacks (paper Eq. 9-10).

``ssim_matrix(a, b)[n, m]`` equals scikit-image's
``structural_similarity(a[n], b[m], gaussian_weights=True, sigma=sigma,
use_sample_covariance=False, data_range=data_range)`` (Wang et al. 2004's
settings) to rounding, without a Python loop over pairs.

How
---
skimage filters with a Gaussian truncated at 3.5 sigma (radius
``r = int(3.5 sigma + 0.5)``, 11 taps at sigma 1.5) and averages the SSIM map
over the image minus an ``r``-pixel border.  Inside that cropped region the
filter window never leaves the image, so the border mode plays no part and
the filter is a plain "valid" correlation: a banded matrix ``G`` per axis,
``filter(x) = Gv @ x @ Gh.T``.  The per-image moments (mean, E[x^2]) are
filtered once per image.  The cross moment E[xy] is the only per-pair term;
by linearity it is ``Gv @ (x * y) @ Gh.T``, which for a chunk of source
images against all targets is two large matrix products (BLAS) over the
stacked products.  On the demo's EIs (450 x 150 pairs, 2 shared cores)
this ran about as fast as ``cv2.sepFilter2D`` over the products and faster
than a per-output-pixel weighted Gram product (``(X * w_p) @ Y.T``, 5x the
flops); a block-banded version of the two products (fewer flops, skinnier
products) was not reliably faster on the loaded test machine.
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage as ndi

from .errors import AamError

__all__ = ["ssim_matrix", "ssim_pair", "gaussian_window"]

_TRUNCATE = 3.5  # skimage's choice for gaussian_weights=True (11 taps at sigma 1.5)


def gaussian_window(sigma: float = 1.5) -> np.ndarray:
    """The 1-D Gaussian weights skimage's SSIM uses (scipy.ndimage's kernel).

    Taken from ``scipy.ndimage.gaussian_filter1d`` applied to a unit impulse,
    so the weights are scipy's own, bit for bit, not a re-derivation.
    """
    r = int(_TRUNCATE * sigma + 0.5)
    delta = np.zeros(2 * r + 1)
    delta[r] = 1.0
    return ndi.gaussian_filter1d(delta, sigma, truncate=_TRUNCATE, mode="constant")


def _valid_operator(n: int, g: np.ndarray) -> np.ndarray:
    """(n - 2r, n) matrix of the valid correlation of a length-n signal with g."""
    k = len(g)
    m = n - k + 1
    op = np.zeros((m, n))
    rows = np.arange(m)[:, None]
    op[rows, rows + np.arange(k)[None, :]] = g  # one band, no loop
    return op


def _check(a, b, data_range, sigma):
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    if a.ndim != 3 or b.ndim != 3 or a.shape[1:] != b.shape[1:]:
        raise AamError(
            f"ssim_matrix needs two image stacks (N, h, w) and (M, h, w) of the same "
            f"image size; got {a.shape} and {b.shape}"
        )
    if data_range is None or not np.isfinite(data_range) or data_range <= 0:
        raise AamError(f"data_range must be a positive number (e.g. 1.0 for images in [0, 1]); got {data_range}")
    if sigma <= 0:
        raise AamError(f"sigma must be positive; got {sigma}")
    r = int(_TRUNCATE * sigma + 0.5)
    if min(a.shape[1:]) < 2 * r + 1:
        raise AamError(f"images of {a.shape[1]}x{a.shape[2]} px are smaller than the {2 * r + 1}-px SSIM window")
    return a, b


def ssim_matrix(a, b, data_range, *, sigma: float = 1.5, K1: float = 0.01, K2: float = 0.03,
                chunk: int | None = None, progress=None) -> np.ndarray:
    """Mean SSIM of every image of ``a`` against every image of ``b``.

    Parameters
    ----------
    a : array_like, shape (N, h, w)
        Source images (e.g. source Expression Images).
    b : array_like, shape (M, h, w)
        Target images of the same size.
    data_range : float
        Dynamic range L of the pixel values (1.0 for EIs); ``c1 = (K1 L)^2``,
        ``c2 = (K2 L)^2``.
    sigma : float
        Standard deviation of the Gaussian window (Wang et al.: 1.5).
    K1, K2 : float
        SSIM constants (Wang et al.: 0.01, 0.03).
    chunk : int, optional
        Source images processed together.  Default: enough to keep the
        per-chunk work near 4 million pixel-pairs (cache-sized, ~32 MB).
    progress : callable, optional
        ``progress(done, total)`` over source images; may raise ``Cancelled``.

    Returns
    -------
    ndarray, shape (N, M)
        SSIM in [-1, 1].  Rows / columns of images holding NaN are NaN.
    """
    a, b = _check(a, b, data_range, sigma)
    n, h, w = a.shape
    m = b.shape[0]
    g = gaussian_window(sigma)
    gv, gh = _valid_operator(h, g), _valid_operator(w, g)
    ho, wo = gv.shape[0], gh.shape[0]
    p = ho * wo
    c1 = (K1 * data_range) ** 2
    c2 = (K2 * data_range) ** 2

    def filt(x):  # (k, h, w) -> (k, ho*wo)
        return np.matmul(np.matmul(gv, x), gh.T).reshape(len(x), p)

    mu_a, mu_b = filt(a), filt(b)
    var_a = filt(a * a) - mu_a**2
    var_b = filt(b * b) - mu_b**2
    # Target-side terms with the constants folded in, reused by every chunk.
    den1_b = (mu_b**2 + c1)[None]
    den2_b = (var_b + c2)[None]
    mu_b_ = mu_b[None]

    if chunk is None:
        chunk = max(1, int(4_000_000 // max(1, m * p)))
    out = np.empty((n, m))
    for i0 in range(0, n, chunk):  # a loop over chunks of rows, not over pairs
        i1 = min(i0 + chunk, n)
        k = i1 - i0
        prod = a[i0:i1, None] * b[None]                      # (k, m, h, w)
        # Horizontal pass as one big product, then the vertical pass batched.
        r = (prod.reshape(k * m * h, w) @ gh.T).reshape(k * m, h, wo)
        e_ab = np.matmul(gv, r).reshape(k, m, p)
        t = (2.0 * mu_a[i0:i1])[:, None] * mu_b_           # 2 mu_a mu_b
        num = t + c1
        # 2 cov + c2 = 2 E[ab] - 2 mu_a mu_b + c2, computed in place.
        e_ab *= 2.0
        e_ab -= t
        e_ab += c2
        num *= e_ab
        den = (mu_a[i0:i1] ** 2)[:, None] + den1_b
        den *= var_a[i0:i1][:, None] + den2_b
        num /= den
        out[i0:i1] = num.mean(axis=-1)
        if progress is not None:
            progress(i1, n)
    return out


def ssim_pair(x, y, data_range, *, sigma: float = 1.5, K1: float = 0.01, K2: float = 0.03) -> float:
    """Mean SSIM of one pair of images (same settings as :func:`ssim_matrix`).

    Parameters
    ----------
    x, y : array_like, shape (h, w)
        The two images.
    data_range : float
        Dynamic range of the pixel values.

    Returns
    -------
    float
    """
    x = np.asarray(x, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    if x.ndim != 2 or x.shape != y.shape:
        raise AamError(f"ssim_pair needs two images of the same 2-D shape; got {x.shape} and {y.shape}")
    return float(ssim_matrix(x[None], y[None], data_range=data_range, sigma=sigma, K1=K1, K2=K2)[0, 0])
