"""SSIM between every pair of two image stacks (paper Eq. 9-10).

``ssim_matrix(a, b)[n, m]`` equals scikit-image's
``structural_similarity(a[n], b[m], gaussian_weights=True, sigma=sigma,
use_sample_covariance=False, data_range=data_range)`` (Wang et al. 2004's
settings) to rounding (~1e-14 on EIs), without a Python loop over pairs.

How
---
skimage filters with a Gaussian truncated at 3.5 sigma (radius
``r = int(3.5 sigma + 0.5)``, 11 taps at sigma 1.5) and averages the SSIM map
over the image minus an ``r``-pixel border.  Inside that cropped region the
window never leaves the image, so the border mode plays no part and the
filter is a plain "valid" correlation.  The per-image moments (mean, E[x^2])
are filtered once per image with banded matrices, pixel-major.  Then:

1. *Exact zeros.*  An output pixel whose window holds only zeros in an image
   has mu = E[x^2] = 0 there exactly (positive weights, sums of exact
   zeros; skimage gets the same exact zeros).  Where that holds for *every*
   image of both stacks, SSIM is ``c1 c2 / (c1 c2) = 1`` for every pair;
   where it holds for every image of one stack, it is
   ``c1 c2 / ((mu^2 + c1)(var + c2))`` of the other image alone.  Both are
   added in closed form; only pixels active in both stacks ("both" pixels)
   get per-pair work.
2. *Windowed Gram products.*  For a "both" pixel p the cross moment of all
   pairs is one matrix product ``(2 w_p * X_p) @ Y_p.T``, ``X_p`` holding the
   window's pixels of every source image, restricted to the input pixels that
   are non-zero in some source *and* some target (elsewhere every product
   x*y is exactly 0).  Two extra rows fold ``- 2 mu_a mu_b + c2`` into the
   same product, which so gives ``2 cov + c2`` directly.  The denominator
   ``(mu_a^2 + mu_b^2 + c1)(var_a + var_b + c2)`` is a rank-4 outer
   structure (a K=4 product), ``2 mu_a mu_b + c1`` rank 2 (K=2).  Per pixel:
   three BLAS products and three in-place ufuncs on an (N, M) block,
   accumulated into the (N, M) sum.  float64 throughout (float32 would
   cancel in ``2 cov + c2`` where cov ~ 0 and c2 = 9e-4).
3. BLAS is held to one thread (threadpoolctl) for the call: OpenBLAS's own
   threads on these small products were 8x *slower* on the loaded 2-core
   machine (73 s vs 9.2 s, 150 x 150 pairs at 64 px).  Optional worker
   threads (``threads=2``) split the pixels; the partition does not depend on
   the thread count, so the result is bitwise the same.

Measurements
------------
2-core shared machine (load average 3-12 from other jobs; medians of 3
interleaved runs; CPU = process time).  "old" = the previous version
(products of every pair, then two dense banded-matrix products over whole
images, SSIM map on all pixels; its speedup was 6.7x at load ~9).

Side by side in one run, 150 source x 150 target demo EIs (22,500 pairs),
load ~6:

===========================  ===============  ===============  ===============
                             64 px            48 px            32 px
===========================  ===============  ===============  ===============
old                          5.71 s  (6.3x)   2.93 s  (11.2x)  1.05 s  (24x)
this, 1 thread               1.12 s  (32x)    0.64 s  (51x)    0.21 s  (121x)
this, 2 threads              1.15 s  (32x)    0.59 s  (56x)    0.21 s  (119x)
this, CPU seconds            0.75             0.39             0.14
max |this - skimage|         4.4e-14          3.2e-14          3.7e-15
===========================  ===============  ===============  ===============

(x = speedup against skimage's loop over the same pairs, timed in the same
run.)  Whole demo (450 x 150 pairs, 48 px, ``benchmarks/ssim_matrix.py``):
1.03 s wall (runs 1.03 / 1.04 / 0.96), 0.98 s CPU, 61x skimage (62.9 s) at
load ~3.5; 1.07 s, 56x at load ~4.9.  At 64 px the
whole demo takes ~2 s CPU (~32x skimage).

Levers tried, each measured against the others in one run:

* Exact zeros (1): of the 54 x 54 = 2916 output pixels at 64 px, 362 are
  zero-windowed in every image (SSIM 1) and 123 active in the sources only;
  2431 need per-pair work (48 px: 58 / 25 / 1361 of 1444; 32 px: 0 / 0 /
  484).  Per pair, the two images' active pixels intersect in 2052 on
  average, so a per-pair restriction would save at most 16% more and does
  not vectorise; not done.  The input pixels non-zero in some source and some
  target are 934 of 4096 (48 px: 555 of 2304), which cuts the cross moment
  from 121 to 45 terms per output pixel (44 at 48 px).
* Cross term (3): the windowed Gram products do ~110k multiply-adds per pair
  at 64 px (old: 408k in the dense banded products, plus the 4096 products
  and ~10 passes over the full map).  ``cv2.sepFilter2D`` over the products
  (restricted to U's box, exact zeros used) was 3x faster than the old dense
  products for the filtering alone, but not SIMD for float64, and the
  products and the SSIM map then dominate: 1.1-1.3x old at 64 px, 1.9x at
  48 px; dropped.  Where the time goes (whole demo, CPU, one thread): at
  48 px 1.05 s = K~46 products 0.53 + K=2 and K=4 products 0.20 + three
  ufuncs 0.15 + building the windows 0.08 + per-image moments etc. 0.09; at
  64 px 2.03 s (0.91 / 0.37 / 0.27 / 0.15).  Gathering the windows from
  image-major arrays (column fancy-indexing) had made the 64 px call 7.7 s
  CPU; the pixel-major layout brought it to 2.0 s.
* Two threads (4): no measurable gain on this machine while other jobs keep
  both cores busy (whole demo, same run, load ~4: 48 px 1.48 s with one
  thread vs 1.56 s with two; 64 px 2.41 s vs 2.62 s; table above: within
  10%), so the default is one thread; ``threads=2`` is there for an idle
  machine.
* Image size (1): chosen in :mod:`aamcore.correspondence.expression` (default 48 px), see
  its docstring for the check that 48 px discriminates like 64 px.
* Mirror symmetry (5): the layout is left-right symmetric, but a pair's SSIM
  map is not (d1 != d2), and mirroring moves work without removing it; no
  exact saving.
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor

import numpy as np

from aamcore.errors import AamError
from aamcore.threads import single_threaded_blas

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
    # Imported here: every CLI command imports this module, and scipy costs ~0.3 s of start-up.
    from scipy import ndimage as ndi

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


def _active(u, gv, gh):
    """Output pixels whose window touches a True pixel of ``u``, flattened."""
    return ((gv @ u.astype(np.float64) @ gh.T) > 0).ravel()


def ssim_matrix(a, b, data_range, *, sigma: float = 1.5, K1: float = 0.01, K2: float = 0.03,
                chunk: int | None = None, progress=None, threads: int | None = None) -> np.ndarray:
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
        Source images per matrix product (default: all of them; smaller
        values bound the (chunk, M) work blocks for very large N).
    progress : callable, optional
        ``progress(done, total)`` with ``total = N``, called from the calling
        thread as blocks of output pixels finish (``done`` counts source
        images' worth of work); may raise ``Cancelled``.
    threads : int, optional
        Worker threads over blocks of output pixels (default 1: a second
        thread gave no measurable gain on the loaded 2-core machine; see the
        module docstring).  BLAS is limited to one thread during the call.

    Returns
    -------
    ndarray, shape (N, M)
        SSIM in [-1, 1].  Rows / columns of images holding NaN or inf are NaN.
    """
    a, b = _check(a, b, data_range, sigma)
    h, w = a.shape[1:]
    g = gaussian_window(sigma)
    gv, gh = _valid_operator(h, g), _valid_operator(w, g)
    c1 = (K1 * data_range) ** 2
    c2 = (K2 * data_range) ** 2

    # Non-finite images give NaN rows / columns; they are computed as zeros
    # so that they do not widen the active region.
    bad_a = ~np.isfinite(a).all(axis=(1, 2))
    bad_b = ~np.isfinite(b).all(axis=(1, 2))
    if bad_a.any():
        a = np.where(bad_a[:, None, None], 0.0, a)
    if bad_b.any():
        b = np.where(bad_b[:, None, None], 0.0, b)

    with single_threaded_blas():
        return _matrix(a, b, bad_a, bad_b, g, gv, gh, c1, c2, chunk, progress, threads)


def _matrix(a, b, bad_a, bad_b, g, gv, gh, c1, c2, chunk, progress, threads):
    n, h, w = a.shape
    m = b.shape[0]
    r = (len(g) - 1) // 2
    ho, wo = gv.shape[0], gh.shape[0]
    P = ho * wo
    # Pixel-major images (h*w, N): a window's pixels are contiguous rows.
    aT = np.ascontiguousarray(a.reshape(n, h * w).T)
    bT = np.ascontiguousarray(b.reshape(m, h * w).T)

    def filt(xT):  # (h*w, k) -> (ho*wo, k), valid correlation, two products
        k = xT.shape[1]
        y = np.matmul(gh, xT.reshape(h, w, k))              # (h, wo, k)
        return (gv @ y.reshape(h, wo * k)).reshape(P, k)

    mu_a, mu_b = filt(aT), filt(bT)
    var_a = filt(aT * aT) - mu_a**2
    var_b = filt(bT * bT) - mu_b**2

    ua = (a != 0).any(axis=0)
    ub = (b != 0).any(axis=0)
    act_a, act_b = _active(ua, gv, gh), _active(ub, gv, gh)
    both = act_a & act_b
    only_a = act_a & ~act_b
    only_b = act_b & ~act_a
    # Closed-form part: SSIM 1 where every window is zero, one-image terms
    # where one stack is zero-windowed.
    out = np.full((n, m), float(P - both.sum() - only_a.sum() - only_b.sum()))
    if only_a.any():
        out += (c1 * c2 / ((mu_a[only_a] ** 2 + c1) * (var_a[only_a] + c2))).sum(axis=0)[:, None]
    if only_b.any():
        out += (c1 * c2 / ((mu_b[only_b] ** 2 + c1) * (var_b[only_b] + c2))).sum(axis=0)[None, :]

    pix = np.flatnonzero(both)
    if len(pix):
        # Input pixels where some product a*b can be non-zero.
        u = (ua & ub).ravel()
        w2 = 2.0 * np.outer(g, g).ravel()   # 2 E[ab]: a power-of-two scale, exact
        offs = (np.arange(2 * r + 1)[:, None] * w + np.arange(2 * r + 1)[None, :]).ravel()
        oi, oj = np.divmod(pix, wo)
        base = oi * w + oj                  # window's top-left input pixel
        wins = []                           # per pixel: U's pixels in the window, 2 * weights
        for bq in base:
            win = bq + offs
            keep = u[win]
            wins.append((win[keep], w2[keep][:, None]))
        kmax = max(len(ix) for ix, _ in wins)
        if chunk is None:
            chunk = n
        chunk = max(1, int(chunk))
        src = [(i0, min(i0 + chunk, n)) for i0 in range(0, n, chunk)]
        # Pixel-major per-image statistics, so that one pixel's are contiguous.
        mua_t, mub_t = mu_a[pix], mu_b[pix]                # (B, n), (B, m)
        vara_t, varb_t = var_a[pix], var_b[pix]
        # Blocks of pixels: the unit of threading and of progress reports.
        nblk = int(min(len(pix), 16))
        blocks = np.array_split(np.arange(len(pix)), nblk)

        def run(block):
            acc = np.zeros((n, m))
            nb = len(block)
            # Left / right factors of the rank-2 term 2 mu_a mu_b + c1
            # (columns 0-1) and of the rank-4 denominator
            # (mu_a^2 + mu_b^2 + c1)(var_a + var_b + c2) =
            # [al ga, al, ga, 1] . [1, de, be, be de] (columns 2-5).
            al = mua_t[block] ** 2
            ga = vara_t[block]
            be = mub_t[block] ** 2 + c1
            de = varb_t[block] + c2
            L = np.empty((nb, n, 6))
            L[..., 0] = 2.0 * mua_t[block]
            L[..., 1] = c1
            L[..., 2] = al * ga
            L[..., 3] = al
            L[..., 4] = ga
            L[..., 5] = 1.0
            R = np.empty((nb, 6, m))
            R[:, 0] = mub_t[block]
            R[:, 1] = 1.0
            R[:, 2] = 1.0
            R[:, 3] = de
            R[:, 4] = be
            R[:, 5] = be * de
            XA = np.empty((kmax + 2, n))   # [-2 mu_a ; c2 ; 2 w x], pixel-major
            XA[1] = c2
            YB = np.empty((kmax + 2, m))   # [mu_b ; 1 ; y]
            YB[1] = 1.0
            num1 = np.empty((chunk, m))
            num2 = np.empty((chunk, m))
            den = np.empty((chunk, m))
            for t, q in enumerate(block):
                idx, wk = wins[q]
                k2 = len(idx) + 2
                np.multiply(mua_t[q], -2.0, out=XA[0])
                np.multiply(aT[idx], wk, out=XA[2:k2])
                YB[0] = mub_t[q]
                np.take(bT, idx, axis=0, out=YB[2:k2])
                xa, yb, lt, rt = XA[:k2], YB[:k2], L[t], R[t]
                for i0, i1 in src:
                    kk = i1 - i0
                    n2, n1, dd = num2[:kk], num1[:kk], den[:kk]
                    np.matmul(xa[:, i0:i1].T, yb, out=n2)        # 2 cov + c2
                    np.matmul(lt[i0:i1, :2], rt[:2], out=n1)     # 2 mu_a mu_b + c1
                    np.matmul(lt[i0:i1, 2:], rt[2:], out=dd)     # denominator
                    n1 *= n2
                    n1 /= dd
                    acc[i0:i1] += n1
            return acc

        threads = max(1, min(int(threads or 1), nblk))
        done = 0
        if threads == 1:
            for blk in blocks:
                out += run(blk)
                done += len(blk)
                if progress is not None:
                    progress(n * done // len(pix), n)
        else:
            ex = ThreadPoolExecutor(threads)
            futs = [ex.submit(run, blk) for blk in blocks]
            try:
                for blk, f in zip(blocks, futs, strict=True):   # fixed order: deterministic sum
                    out += f.result()
                    done += len(blk)
                    if progress is not None:
                        progress(n * done // len(pix), n)
            finally:
                for f in futs:
                    f.cancel()
                ex.shutdown(wait=True)
    elif progress is not None:
        progress(n, n)
    out /= P
    out[bad_a] = np.nan
    out[:, bad_b] = np.nan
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
