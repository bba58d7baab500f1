"""Mappings between the parameters of two models (METHOD.md §5, §7; paper §3).

One interface for every method::

    reg = make_regressor("sparse").fit(X, Y)     # X (M, a) source, Y (M, b) target
    Y_hat = reg.predict(X_new)                    # (K, b)
    reg.matrices()["W"]                           # (b, a), for display
    reg.save("lower.sparse.npz"); Regressor.load("lower.sparse.npz")

Methods: ``theobald`` (no pairs; W = B_t^T A B_s), ``ridge`` (Eq. 2-3), ``sparse``
(Eq. 5, per output column), ``gp`` (multi-output GP with a convolution-process
covariance), ``independent_gp`` (one scikit-learn GP per output, a baseline) and
``mean`` (always the training mean).  Learnt linear methods centre X and Y (an
intercept); their lambda is chosen by cross-validation on the pairs.
:func:`leave_one_out` evaluates a method as METHOD.md §7 asks, with exclusion of
pairs that share a target frame or sit within ``window`` source frames.
See docs/MAPPING.md for the objectives and the GP covariance.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Self

import numpy as np

from aamcore.errors import AamError, ModelError
from aamcore.io.atomic import atomic_save_npz
from aamcore.threads import single_threaded_blas

__all__ = [
    "METHODS", "PARTS", "Regressor", "make_regressor", "load_regressor", "resolve_method",
    "theobald_shape_map", "theobald_texture_map", "frame_groups", "loo_exclusion_masks",
    "leave_one_out", "LooResult", "rmse", "point_rmse",
]

FORMAT = "aamcore.mapping.base"
VERSION = 1
MIN_PAIRS = 3
#: The three parameter sets a mapping maps, and the FrameParams field of each.
PARTS = {"upper": "u", "lower": "l", "texture": "t"}
#: Methods :func:`make_regressor` knows.
METHODS = ("theobald", "ridge", "sparse", "gp", "convolution_gp", "independent_gp", "mean")


# ----------------------------------------------------------------------------- checks
def _as_matrix(a, name: str) -> np.ndarray:
    try:
        a = np.asarray(a, dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise ModelError(f"{name} is not a numeric array: {e}") from None
    if a.ndim != 2:
        raise ModelError(f"{name} must be a 2-D array (rows = pairs), got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        bad = np.unique(np.nonzero(~np.isfinite(a))[0])[:5].tolist()
        raise ModelError(f"{name} holds NaN or infinite values (rows {bad}...)")
    return a


def _check_pairs(X, Y) -> tuple[np.ndarray, np.ndarray]:
    X, Y = _as_matrix(X, "X (source parameters)"), _as_matrix(Y, "Y (target parameters)")
    if len(X) != len(Y):
        raise ModelError(f"X has {len(X)} rows but Y has {len(Y)}: one row per pair in both")
    if len(X) < MIN_PAIRS:
        raise ModelError(f"{len(X)} correspondence pairs: at least {MIN_PAIRS} are needed to learn a mapping")
    if X.shape[1] == 0 or Y.shape[1] == 0:
        raise ModelError(f"X and Y need at least one column, got {X.shape} and {Y.shape}")
    return X, Y


def _splits(M: int, groups, n_splits: int = 5) -> list:
    """Cross-validation folds over the pairs.

    With ``groups``, pairs of one group stay on one side (GroupKFold).  Without,
    contiguous blocks (KFold without shuffling): pairs come in frame order and
    neighbouring frames are near-copies, so a shuffled split would flatter small
    lambdas.
    """
    idx = np.zeros((M, 1))
    if groups is not None:
        groups = np.asarray(groups)
        if len(groups) != M:
            raise ModelError(f"groups has {len(groups)} entries for {M} pairs")
        k = min(n_splits, len(np.unique(groups)))
        if k >= 2:
            from sklearn.model_selection import GroupKFold

            return list(GroupKFold(n_splits=k).split(idx, groups=groups))
    from sklearn.model_selection import KFold  # lazily: importing scikit-learn costs ~1 s of start-up

    return list(KFold(n_splits=min(n_splits, M)).split(idx))


# ----------------------------------------------------------------------------- base
class Regressor:
    """A mapping from source parameters (a,) to target parameters (b,).

    Subclasses set ``method`` and implement ``fit``, ``predict``, ``matrices``,
    ``_arrays`` and ``_from``.  ``n_in`` / ``n_out`` are a and b once fitted.
    """

    method = ""

    def __init__(self):
        # Sizes a and b: ints once fitted, None before (checked by _check_fitted_input).
        self.n_in: Any = None
        self.n_out: Any = None

    # -- interface
    def fit(self, X, Y, groups=None) -> Self:
        """Learn the mapping from pairs (rows of X and Y); returns self."""
        raise NotImplementedError

    def predict(self, X) -> np.ndarray:
        """Map source parameters (K, a) to target parameters (K, b)."""
        raise NotImplementedError

    def matrices(self) -> dict:
        """Learnt matrices for display, e.g. ``{"W": (b, a)}``."""
        raise NotImplementedError

    # -- helpers
    def _check_fitted_input(self, X) -> np.ndarray:
        if self.n_in is None:
            raise ModelError(f"the {self.method} mapping has not been fitted")
        X = np.asarray(X, dtype=np.float64)
        if X.ndim == 1:
            X = X[None, :]
        X = _as_matrix(X, "X (source parameters)")
        if X.shape[1] != self.n_in:
            raise ModelError(f"the {self.method} mapping takes {self.n_in} source parameters, got {X.shape[1]}")
        return X

    # -- persistence
    def to_arrays(self) -> dict:
        """All state as named arrays (what :meth:`save` writes)."""
        if self.n_in is None:
            raise ModelError(f"the {self.method} mapping has not been fitted; nothing to save")
        arrays = {"format": np.array(FORMAT), "version": np.array(VERSION),
                  "method": np.array(self.method), "n_in": np.array(self.n_in),
                  "n_out": np.array(self.n_out)}
        arrays.update(self._arrays())
        return arrays

    @staticmethod
    def from_arrays(arrays, where: str = "<arrays>") -> Regressor:
        """Rebuild a regressor from :meth:`to_arrays` output (or a loaded .npz)."""
        try:
            if str(arrays["format"]) != FORMAT:
                raise ModelError(f"{where}: not a mapping file (format {str(arrays['format'])!r})")
            version = int(arrays["version"])
            if version > VERSION:
                raise ModelError(f"{where}: mapping file version {version} is newer than this program ({VERSION})")
            method = str(arrays["method"])
            if method not in _CLASSES:
                raise ModelError(f"{where}: unknown mapping method {method!r}")
            reg = _CLASSES[method]._from(arrays)
            reg.n_in, reg.n_out = int(arrays["n_in"]), int(arrays["n_out"])
        except AamError:
            raise
        except (KeyError, ValueError, TypeError, IndexError) as e:
            raise ModelError(f"{where}: corrupt mapping file ({type(e).__name__}: {e})") from None
        return reg

    def save(self, path) -> Path:
        """Write the mapping to a versioned ``.npz`` file atomically."""
        return atomic_save_npz(path, **self.to_arrays())

    @staticmethod
    def load(path) -> Regressor:
        """Read a mapping written by :meth:`save`; bad files raise ModelError."""
        return load_regressor(path)

    def _arrays(self) -> dict:
        raise NotImplementedError

    @classmethod
    def _from(cls, arrays) -> Regressor:
        raise NotImplementedError


def load_regressor(path) -> Regressor:
    """Read a mapping file written by :meth:`Regressor.save`."""
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except FileNotFoundError:
        raise ModelError(f"{path}: mapping file not found") from None
    except Exception as e:  # zipfile / numpy raise many types for a damaged file
        raise ModelError(f"{path}: cannot read mapping file ({type(e).__name__}: {e})") from None
    return Regressor.from_arrays(arrays, where=str(path))


# ----------------------------------------------------------------------------- linear
class _Linear(Regressor):
    """Y = y_mean + (X - x_mean) W^T; subclasses learn W.

    ``prior`` (a ``(b, a)`` matrix W0, e.g. Theobald's map) makes the penalty pull W towards
    W0 instead of towards 0: the subclass learns ``W - W0`` from the residuals
    ``Y_c - X_c W0^T``.  Where the pairs say little (a direction the pairs' targets do not
    follow), the prediction keeps W0's instead of shrinking to the mean.
    """

    def __init__(self, lam=None, n_splits: int = 5, prior=None):
        super().__init__()
        self.lam = lam                 # fixed lambda (paper units); None = cross-validate
        self.n_splits = n_splits
        self.prior = None if prior is None else _as_matrix(prior, "prior W0")
        self.lambda_: float | None = None  # the lambda used, in the paper's units
        # Arrays once fitted (None before).
        self.W: Any = None
        self.x_mean: Any = None
        self.y_mean: Any = None

    def predict(self, X):
        X = self._check_fitted_input(X)
        return self.y_mean + (X - self.x_mean) @ self.W.T

    def matrices(self):
        return {"W": self.W.copy()}

    def _arrays(self):
        return {"W": self.W, "x_mean": self.x_mean, "y_mean": self.y_mean,
                "lambda_": np.array(np.nan if self.lambda_ is None else self.lambda_)}

    @classmethod
    def _from(cls, arrays):
        reg = cls()
        reg.W = np.asarray(arrays["W"], dtype=np.float64)
        reg.x_mean = np.asarray(arrays["x_mean"], dtype=np.float64)
        reg.y_mean = np.asarray(arrays["y_mean"], dtype=np.float64)
        lam = float(arrays["lambda_"])
        reg.lambda_ = None if np.isnan(lam) else lam
        if reg.W.ndim != 2 or reg.x_mean.shape != (reg.W.shape[1],) or reg.y_mean.shape != (reg.W.shape[0],):
            raise ModelError("corrupt mapping file: W, x_mean and y_mean do not agree in size")
        return reg

    def _start(self, X, Y):
        X, Y = _check_pairs(X, Y)
        self.n_in, self.n_out = X.shape[1], Y.shape[1]
        self.x_mean, self.y_mean = X.mean(0), Y.mean(0)
        if self.prior is not None:
            if self.prior.shape != (Y.shape[1], X.shape[1]):
                raise ModelError(f"prior W0 is {self.prior.shape}, the pairs need {(Y.shape[1], X.shape[1])}")
            Y = Y - X @ self.prior.T   # learn the correction to W0 (the intercept absorbs the rest)
        return X, Y, X - self.x_mean, Y - Y.mean(0)

    def _finish(self, W):
        self.W = W if self.prior is None else W + self.prior


class RidgeRegressor(_Linear):
    """Eq. 2-3: min ||Y - W X||^2 + lambda ||W||^2 on centred data.

    W = Y X^T (X X^T + lambda I)^-1 (paper layout, columns = pairs).  lambda is
    chosen from a grid by cross-validation, scaled per pair (lambda / M) so that
    folds of different sizes regularise alike.
    """

    method = "ridge"

    def fit(self, X, Y, groups=None):
        X, Y, Xc, Yc = self._start(X, Y)
        M = len(X)
        if self.lam is None:
            per_pair = self._cv(X, Y, _splits(M, groups, self.n_splits))
            self.lambda_ = per_pair * M
        else:
            self.lambda_ = float(self.lam)
        # sklearn's Ridge minimises ||y - Xw||^2 + alpha ||w||^2: alpha is the paper's lambda.
        from sklearn.linear_model import Ridge

        r = Ridge(alpha=self.lambda_, fit_intercept=False, solver="svd").fit(Xc, Yc)
        self._finish(np.atleast_2d(r.coef_))
        return self

    @staticmethod
    def _cv(X, Y, splits) -> float:
        # One SVD per fold gives the held-out error for every lambda at once, which a
        # loop of sklearn Ridge fits (or RidgeCV, which does not take groups) would not.
        Xc = X - X.mean(0)
        top = np.linalg.svd(Xc, compute_uv=False)[0] ** 2 / len(X)
        grid = top * np.logspace(-8, 1, 28)          # per-pair lambda
        err = np.zeros(len(grid))
        for tr, te in splits:
            mx, my = X[tr].mean(0), Y[tr].mean(0)
            U, s, Vt = np.linalg.svd(X[tr] - mx, full_matrices=False)
            uy = U.T @ (Y[tr] - my)                                   # (r, b)
            xv = (X[te] - mx) @ Vt.T                                  # (t, r)
            f = s[None, :] / (s[None, :] ** 2 + grid[:, None] * len(tr))  # (L, r)
            pred = np.einsum("tr,lr,rb->ltb", xv, f, uy) + my
            err += ((pred - Y[te][None]) ** 2).sum(axis=(1, 2))
        return float(grid[np.argmin(err)])


class SparseRegressor(_Linear):
    """Eq. 5: per output column, min_w ||X w - y||^2 + lambda ||w||_1 (centred data).

    scikit-learn's Lasso minimises (1 / (2M)) ||y - X w||^2 + alpha ||w||_1, so the
    paper's lambda = 2 M alpha.  One lambda for all columns (as the paper's
    lambda_S), chosen by cross-validation over a grid of alpha (per-pair units).
    """

    method = "sparse"

    def __init__(self, lam=None, n_splits: int = 5, tol: float = 1e-10, prior=None):
        super().__init__(lam, n_splits, prior)
        self.tol = tol

    def fit(self, X, Y, groups=None):
        X, Y, Xc, Yc = self._start(X, Y)
        M = len(X)
        if self.lam is None:
            alpha = self._cv(X, Y, _splits(M, groups, self.n_splits))
            self.lambda_ = 2.0 * M * alpha
        else:
            self.lambda_ = float(self.lam)
            alpha = self.lambda_ / (2.0 * M)
        if alpha <= 0:
            raise ModelError("the sparse mapping needs lambda > 0")
        # A tight tolerance: the solution is checked against an independent QP solver.
        from sklearn.linear_model import Lasso

        las = Lasso(alpha=alpha, fit_intercept=False, tol=self.tol, max_iter=200_000).fit(Xc, Yc)
        self._finish(np.atleast_2d(las.coef_))
        return self

    @staticmethod
    def _cv(X, Y, splits) -> float:
        Xc, Yc = X - X.mean(0), Y - Y.mean(0)
        amax = np.abs(Xc.T @ Yc).max() / len(X)     # above this every weight is 0
        if amax <= 0:
            return 1.0
        grid = amax * np.logspace(0, -4, 20)
        err = np.zeros(len(grid))
        for tr, te in splits:
            mx, my = X[tr].mean(0), Y[tr].mean(0)
            W = _lasso_grid(X[tr] - mx, Y[tr] - my, 2.0 * len(tr) * grid)     # (L, a, b)
            pred = np.einsum("ta,lab->ltb", X[te] - mx, W) + my
            err += ((pred - Y[te][None]) ** 2).sum(axis=(1, 2))
        return float(grid[np.argmin(err)])


def _lasso_grid(A, B, lams, n_iter: int = 200) -> np.ndarray:
    """Approximate Eq. 5 solutions for every column of B and every lambda at once: (L, a, b).

    Used only to choose lambda by cross-validation, where a few hundred
    accelerated proximal-gradient (FISTA) steps rank the lambdas the same as
    exact solutions (checked against LARS paths on the demo's pairs).  Written
    here because scikit-learn solves one column and one lambda per call: on
    texture parameters (55 inputs, 50 outputs, 20 lambdas, 5 folds) its Python
    overhead and coordinate-descent sweeps took over a minute; this takes about
    a second.  The step uses a diagonal majoriser of the Hessian 2 A^T A
    (Gershgorin row sums), which is tight when the inputs are PCA parameters
    (nearly uncorrelated), so convergence is fast without tuning.
    """
    G, C = A.T @ A, A.T @ B
    a, b, L = A.shape[1], B.shape[1], len(lams)
    D = 2.0 * np.abs(G).sum(1)
    D = np.where(D > 0, D, 1.0)[:, None, None]            # (a, 1, 1)
    thr = np.asarray(lams, dtype=np.float64)[None, :, None] / D   # (a, L, 1)
    W = np.zeros((a, L, b))
    Z = W.copy()
    t = 1.0
    for _ in range(n_iter):
        # One (a x a) @ (a x L*b) product per step: every column and lambda together.
        grad = 2.0 * ((G @ Z.reshape(a, L * b)).reshape(a, L, b) - C[:, None, :])
        Wn = Z - grad / D
        Wn = np.sign(Wn) * np.maximum(np.abs(Wn) - thr, 0.0)
        tn = 0.5 * (1.0 + np.sqrt(1.0 + 4.0 * t * t))
        Z = Wn + ((t - 1.0) / tn) * (Wn - W)
        W, t = Wn, tn
    return W.transpose(1, 0, 2)


class MeanRegressor(Regressor):
    """The trivial predictor: always the training mean of Y (METHOD.md §7)."""

    method = "mean"

    def fit(self, X, Y, groups=None):
        X, Y = _check_pairs(X, Y)
        self.n_in, self.n_out = X.shape[1], Y.shape[1]
        self.y_mean = Y.mean(0)
        return self

    def predict(self, X):
        X = self._check_fitted_input(X)
        return np.repeat(self.y_mean[None], len(X), axis=0)

    def matrices(self):
        return {"W": np.zeros((self.n_out, self.n_in))}

    def _arrays(self):
        return {"y_mean": self.y_mean}

    @classmethod
    def _from(cls, arrays):
        reg = cls()
        reg.y_mean = np.asarray(arrays["y_mean"], dtype=np.float64).ravel()
        return reg


# ----------------------------------------------------------------------------- theobald
def _similarity_matrix(src: np.ndarray, tgt: np.ndarray) -> np.ndarray:
    """2x2 scale*rotation that best maps centred ``src`` (n, 2) onto centred ``tgt``."""
    a, b = src - src.mean(0), tgt - tgt.mean(0)
    den = (a ** 2).sum()
    if den <= 0:
        raise ModelError("the source mean shape is degenerate (all points equal)")
    # Least squares over [[c, -s], [s, c]]: closed form (Umeyama without reflection).
    c = (a * b).sum() / den
    s = (a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]).sum() / den
    return np.array([[c, -s], [s, c]])


def _project_rows(B: np.ndarray, D: np.ndarray) -> np.ndarray:
    """Least-squares coordinates of the columns of D (N, k) in the row basis B (k2, N)."""
    # For orthonormal rows this is B @ D; lstsq also serves bases that are not.
    return np.linalg.lstsq(B.T, D, rcond=None)[0]


def theobald_shape_map(src_model_mean, src_components, tgt_model_mean, tgt_components) -> np.ndarray:
    """Theobald et al. (2007) shape map, W = B_t^T A B_s (needs no pairs).

    A source deviation ``B_s^T p`` (per-point displacements) is rotated and scaled by
    the similarity that aligns the source mean shape to the target mean shape, then
    projected onto the target basis.

    Parameters
    ----------
    src_model_mean, tgt_model_mean : (n, 2) ndarray
        Mean shapes of the two models (same markup, same point order).
    src_components, tgt_components : (k1, 2n), (k2, 2n) ndarray
        Shape bases, one mode per row, flattened like ``mean.ravel()``
        (x0, y0, x1, y1, ...), as ``ShapeModel.components``.

    Returns
    -------
    (k2, k1) ndarray
        W such that target params = W @ source params.
    """
    ms, mt = _as_matrix(src_model_mean, "source mean shape"), _as_matrix(tgt_model_mean, "target mean shape")
    Bs, Bt = _as_matrix(src_components, "source components"), _as_matrix(tgt_components, "target components")
    n = len(ms)
    if ms.shape != (n, 2) or mt.shape != (n, 2):
        raise ModelError(f"mean shapes must both be (n, 2) with the same n, got {ms.shape} and {mt.shape}")
    if Bs.shape[1] != 2 * n or Bt.shape[1] != 2 * n:
        raise ModelError(f"components must have 2n = {2 * n} columns, got {Bs.shape} and {Bt.shape}")
    A = _similarity_matrix(ms, mt)
    # Apply A to every point of every source mode: (k1, n, 2) @ A^T.
    moved = (Bs.reshape(len(Bs), n, 2) @ A.T).reshape(len(Bs), 2 * n)
    return _project_rows(Bt, moved.T)


def theobald_texture_map(src_texture_components, tgt_texture_components, warp_src_to_tgt) -> np.ndarray:
    """Theobald et al. (2007) texture map: source modes warped to the target frame, projected.

    Parameters
    ----------
    src_texture_components : (k1, N1) ndarray
        Source texture basis (rows), in the source reference frame.
    tgt_texture_components : (k2, N2) ndarray
        Target texture basis (rows), in the target reference frame.
    warp_src_to_tgt : callable or (N2, N1) sparse / dense matrix
        Linear map of a source reference-frame texture vector (N1,) to the target
        reference frame (N2,), supplied by the caller (e.g. the piecewise-affine warp
        between the two mean shapes, sampled as a sparse interpolation matrix).
        A callable is applied to each source mode; it must be linear, since the
        mode is a deviation from the mean.

    Returns
    -------
    (k2, k1) ndarray
    """
    Bs = _as_matrix(src_texture_components, "source texture components")
    Bt = _as_matrix(tgt_texture_components, "target texture components")
    if callable(warp_src_to_tgt):
        try:
            moved = np.stack([np.asarray(warp_src_to_tgt(b), dtype=np.float64).ravel() for b in Bs], axis=1)
        except AamError:
            raise
        except Exception as e:
            raise ModelError(f"the texture warp failed on a source mode: {type(e).__name__}: {e}") from None
    else:
        Wp = warp_src_to_tgt
        if Wp.shape != (Bt.shape[1], Bs.shape[1]):
            raise ModelError(f"the warp matrix must be (N2, N1) = {(Bt.shape[1], Bs.shape[1])}, got {Wp.shape}")
        moved = Wp @ Bs.T
        import scipy.sparse

        moved = moved.toarray() if scipy.sparse.issparse(moved) else np.asarray(moved)
    if moved.shape[0] != Bt.shape[1]:
        raise ModelError(f"the warp gives {moved.shape[0]} values, the target texture has {Bt.shape[1]}")
    return _project_rows(Bt, moved)


class TheobaldRegressor(Regressor):
    """The Theobald baseline as a regressor: predict = X W^T, no intercept.

    Parameters are deviations from each model's mean, so a zero source deviation
    maps to a zero target deviation.  ``fit`` ignores the pairs (it only checks sizes).
    """

    method = "theobald"

    def __init__(self, W=None):
        super().__init__()
        self.W: Any = None
        if W is not None:
            self.W = _as_matrix(W, "Theobald W")
            self.n_out, self.n_in = self.W.shape

    def fit(self, X=None, Y=None, groups=None):
        if self.W is None:
            raise ModelError("the theobald mapping needs W (theobald_shape_map / theobald_texture_map)")
        if X is not None and Y is not None:
            X, Y = _as_matrix(X, "X (source parameters)"), _as_matrix(Y, "Y (target parameters)")
            if X.shape[1] != self.n_in or Y.shape[1] != self.n_out:
                raise ModelError(f"theobald W is {self.W.shape} (b x a) but the pairs are "
                                 f"a={X.shape[1]}, b={Y.shape[1]}")
        return self

    def predict(self, X):
        return self._check_fitted_input(X) @ self.W.T

    def matrices(self):
        return {"W": self.W.copy()}

    def _arrays(self):
        return {"W": self.W}

    @classmethod
    def _from(cls, arrays):
        return cls(np.asarray(arrays["W"], dtype=np.float64))


# ----------------------------------------------------------------------------- GP
def _sqdist(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    d = (A ** 2).sum(1)[:, None] + (B ** 2).sum(1)[None, :] - 2 * A @ B.T
    return np.maximum(d, 0.0)


class _ConvKernel:
    """Convolution-process covariance for b outputs and Q shared latent processes,
    plus one independent latent process per output (Boyle & Frean 2005); see
    docs/MAPPING.md.

    theta = [log v (b), log u (Q), s (b*Q), log w (b), log h (b), log noise (b)]:
    v_d = 1/P_d, the width of output d's smoothing kernel; u_q = 1/Lambda_q, that of
    latent q; s the shared amplitudes (signed: outputs may be anti-correlated); w_d
    and h_d width and variance of output d's own (independent) part; noise_d its
    noise variance.  With sigma2 = v_d + v_d' + u_q and
    rho = sqrt((2 v_d + u_q)(2 v_d' + u_q)) / sigma2,
    K_dd'(x, x') = sum_q s_dq s_d'q rho^(a/2) exp(-r^2 / (2 sigma2))
                   + [d = d'] (h_d exp(-r^2 / (2 w_d)) + noise_d [x = x']).
    """

    def __init__(self, b: int, Q: int, a: int):
        self.b, self.Q, self.a = b, Q, a

    def n_params(self):
        return 4 * self.b + self.Q + self.b * self.Q

    def unpack(self, theta):
        b, Q = self.b, self.Q
        v = np.exp(theta[:b])
        u = np.exp(theta[b:b + Q])
        k = b + Q + b * Q
        s = theta[b + Q:k].reshape(b, Q)
        w, h, noise = np.exp(theta[k:k + b]), np.exp(theta[k + b:k + 2 * b]), np.exp(theta[k + 2 * b:])
        return v, u, s, w, h, noise

    def shared(self, theta, R):
        """Amplitude-free shared blocks (b, b, Q, n1, n2), amplitudes (b, b, Q), sigma2."""
        v, u, s = self.unpack(theta)[:3]
        sig2 = v[:, None, None] + v[None, :, None] + u[None, None, :]
        wq = 2 * v[:, None] + u[None, :]                       # (b, Q)
        fac = (np.sqrt(wq[:, None, :] * wq[None, :, :]) / sig2) ** (self.a / 2)
        base = fac[..., None, None] * np.exp(-R[None, None, None] / (2 * sig2[..., None, None]))
        return base, s[:, None, :] * s[None, :, :], sig2

    def own(self, theta, R):
        """Independent parts, (b, n1, n2) (noise excluded)."""
        w, h = self.unpack(theta)[3:5]
        return h[:, None, None] * np.exp(-R[None] / (2 * w[:, None, None]))

    def matrix(self, theta, R, noise=False):
        """The covariance between two input sets as a (b n1, b n2) matrix, output-major."""
        base, amp, _ = self.shared(theta, R)
        K = np.einsum("deq,deqij->diej", amp, base)
        own = self.own(theta, R)
        for d in range(self.b):
            K[d, :, d, :] += own[d]
        n1, n2 = R.shape
        K = K.reshape(self.b * n1, self.b * n2)
        if noise:
            K[np.diag_indices_from(K)] += np.repeat(self.unpack(theta)[5], n1) + 1e-8
        return K


def _gp_nll(theta, kern: _ConvKernel, R, y, M):
    """Negative log marginal likelihood and its analytic gradient (checked by finite
    differences in the tests)."""
    import scipy.linalg
    import scipy.linalg.lapack

    b, a = kern.b, kern.a
    v, u, s, w, h, noise = kern.unpack(theta)
    K = kern.matrix(theta, R, noise=True)
    c, info = scipy.linalg.lapack.dpotrf(K, lower=1, clean=1)
    if info != 0:
        return 1e25, np.zeros_like(theta)
    alpha = scipy.linalg.cho_solve((c, True), y, check_finite=False)
    nll = 0.5 * y @ alpha + np.log(np.diag(c)).sum() + 0.5 * len(y) * np.log(2 * np.pi)
    # dL/dtheta = 0.5 tr((alpha alpha^T - K^-1) dK/dtheta): contract A with each block.
    Kinv, info = scipy.linalg.lapack.dpotri(c, lower=1)
    Kinv = np.tril(Kinv) + np.tril(Kinv, -1).T
    A = (np.outer(alpha, alpha) - Kinv).reshape(b, M, b, M)
    base, amp, sig2 = kern.shared(theta, R)
    # d log(base) / d sigma2 = -(a/2) / sigma2 + r^2 / (2 sigma2^2)
    dls = -(a / 2) / sig2[..., None, None] + R[None, None, None] / (2 * sig2[..., None, None] ** 2)
    cb = np.einsum("diej,deqij->deq", A, base)
    ch = np.einsum("diej,deqij->deq", A, base * dls)
    cg, chs = cb * amp, ch * amp
    wq = 2 * v[:, None] + u[None, :]
    g_logv = ((a / 2) * (v[:, None] / wq)[:, None, :] * cg + v[:, None, None] * chs).sum(axis=(1, 2))
    g_logu = 0.5 * ((a / 4) * u[None, None, :] * (1 / wq[:, None, :] + 1 / wq[None, :, :]) * cg
                    + u[None, None, :] * chs).sum(axis=(0, 1))
    g_s = np.einsum("deq,eq->dq", cb, s)
    Add = np.einsum("didj->dij", A)
    own = kern.own(theta, R)
    g_logh = 0.5 * (Add * own).sum(axis=(1, 2))
    g_logw = 0.5 * (Add * own * R[None] / (2 * w[:, None, None])).sum(axis=(1, 2))
    g_noise = 0.5 * noise * np.einsum("dii->d", Add)
    grad = np.concatenate([g_logv, g_logu, g_s.ravel(), g_logw, g_logh, g_noise])
    return nll, -grad


class ConvolutionGP(Regressor):
    """Multi-output GP with a convolution-process covariance (Boyle & Frean 2005;
    Alvarez & Lawrence 2008), hyperparameters by maximum marginal likelihood.

    scikit-learn's GaussianProcessRegressor treats outputs independently (no
    cross-covariances), hence this small implementation.  Inputs are centred and
    divided by one global scale (so distances stay shape-space distances), outputs
    centred and scaled per column.  The joint covariance is (M b)^2; when M b
    exceeds ``max_joint`` the outputs are split into consecutive blocks, each its
    own multi-output GP (cross-covariances only within a block).

    Parameters
    ----------
    n_latent : int
        Q, the number of shared latent processes (each output also has its own).
    restarts : int
        Random restarts of L-BFGS-B after the first (data-driven) start.
    max_iter : int
        L-BFGS-B iterations per start (bounds the runtime).
    init : ndarray, optional
        Starting hyperparameters ``theta_`` (e.g. of a fit on more pairs); one start
        only is then made.  With ``max_iter=0`` they are kept as they are and only
        the posterior is computed.
    """

    method = "convolution_gp"

    def __init__(self, n_latent: int = 1, restarts: int = 0, max_iter: int = 40, init=None,
                 seed: int = 0, max_joint: int = 600, split=None):
        super().__init__()
        self.n_latent, self.restarts, self.max_iter = n_latent, restarts, max_iter
        self.init, self.seed, self.max_joint = init, seed, max_joint
        self.split = split
        self.blocks: list = []  # list of (output indices, theta, alpha (M*b_k,))

    def fit(self, X, Y, groups=None):
        """Learn hyperparameters and posterior from the pairs (``groups`` unused:
        the marginal likelihood, not cross-validation, sets the hyperparameters)."""
        X, Y = _check_pairs(X, Y)
        M = len(X)
        self.n_in, self.n_out = X.shape[1], Y.shape[1]
        self.x_mean = X.mean(0)
        self.x_scale = float(np.sqrt(((X - self.x_mean) ** 2).sum(1).mean())) or 1.0
        self.y_mean = Y.mean(0)
        self.y_scale = Y.std(0)
        self.y_scale[self.y_scale <= 0] = 1.0
        self.Xn = (X - self.x_mean) / self.x_scale
        Yn = self._Yn = (Y - self.y_mean) / self.y_scale
        R = _sqdist(self.Xn, self.Xn)
        if self.split is not None:
            split = [np.asarray(i, dtype=int) for i in self.split]
        else:
            split = np.array_split(np.arange(self.n_out), int(np.ceil(M * self.n_out / self.max_joint)))
        inits: list = [None] * len(split)
        if self.init is not None:
            given = self.init if isinstance(self.init, (list, tuple)) else [self.init]
            if len(given) != len(split):
                raise ModelError(f"gp init has hyperparameters for {len(given)} output blocks, "
                                 f"this gp has {len(split)}")
            inits = [np.asarray(g, dtype=np.float64).ravel() for g in given]
            for g, idx in zip(inits, split, strict=True):
                if len(g) != self._kernel(len(idx)).n_params():
                    raise ModelError(f"gp init has {len(g)} hyperparameters, this gp needs "
                                     f"{self._kernel(len(idx)).n_params()}")
        self.blocks = []
        for idx, init in zip(split, inits, strict=True):
            theta, _ = self._optimise(R, Yn[:, idx], init)
            self.blocks.append((idx, theta, self._alpha(theta, R, Yn[:, idx])))
        self.theta_ = self.blocks[0][1] if len(self.blocks) == 1 else None
        return self

    def _kernel(self, b):
        return _ConvKernel(b, min(self.n_latent, b), self.n_in)

    def _start_theta(self, Yb, rng, jitter: bool):
        b = Yb.shape[1]
        Q = self._kernel(b).Q
        # Shared amplitudes along the leading eigenvectors of the output covariance
        # (small, and not zero: s = 0 is a stationary point of the likelihood); most
        # of each output's variance starts in its own part.
        ev, V = np.linalg.eigh(np.atleast_2d(np.cov(Yb.T)))
        s = 0.5 * V[:, ::-1][:, :Q] * np.sqrt(np.maximum(ev[::-1][:Q], 1e-3))
        logv, logu = np.full(b, np.log(0.25)), np.full(Q, np.log(0.5))
        logw, logh, logn = np.full(b, np.log(1.0)), np.full(b, np.log(0.6)), np.full(b, np.log(0.1))
        if jitter:
            logv, logu, logw, logh, logn = (x + rng.normal(0, 0.7, x.shape) for x in (logv, logu, logw, logh, logn))
            s = s * rng.uniform(0.5, 1.5, s.shape) * rng.choice([-1, 1], Q)
        return np.concatenate([logv, logu, s.ravel(), logw, logh, logn])

    @staticmethod
    def _bounds(b, Q):
        width, amp = (np.log(1e-4), np.log(1e3)), (np.log(1e-6), np.log(10.0))
        return [width] * (b + Q) + [(-10.0, 10.0)] * (b * Q) + [width] * b + [amp] * (2 * b)

    def _optimise(self, R, Yb, init):
        import scipy.optimize  # lazily: the transfer path never imports scipy

        M, b = Yb.shape
        kern = self._kernel(b)
        y = Yb.T.ravel()                      # output-major: y[d*M + i]
        rng = np.random.default_rng(self.seed)
        if init is not None:
            starts, n_restarts = [init], 0
        else:
            starts, n_restarts = [self._start_theta(Yb, rng, False)], self.restarts
        starts += [self._start_theta(Yb, rng, True) for _ in range(n_restarts)]
        if self.max_iter == 0 and init is not None:      # fixed hyperparameters: posterior only
            self.nll_ = None
            return starts[0], None
        best = None
        # Matrices of a few hundred rows: BLAS threads cost more than they give
        # (4x slower on a busy 2-core machine), so one thread while optimising.
        with single_threaded_blas():
            for th0 in starts:
                res = scipy.optimize.minimize(_gp_nll, th0, args=(kern, R, y, M), jac=True, method="L-BFGS-B",
                                              bounds=self._bounds(b, kern.Q), options={"maxiter": self.max_iter})
                if best is None or res.fun < best[1]:
                    best = (res.x, float(res.fun))
        assert best is not None  # there is always a first start
        self.nll_ = best[1]
        return best

    def _alpha(self, theta, R, Yb):
        import scipy.linalg

        K = self._kernel(Yb.shape[1]).matrix(theta, R, noise=True)
        with single_threaded_blas():
            return scipy.linalg.cho_solve(scipy.linalg.cho_factor(K, lower=True), Yb.T.ravel())

    def log_marginal_likelihood(self, theta=None) -> float:
        """Log marginal likelihood of the (normalised) training pairs at ``theta``
        (default: the fitted hyperparameters).  Needs a one-block fit in this session."""
        if len(self.blocks) != 1 or getattr(self, "_Yn", None) is None:
            raise ModelError("log_marginal_likelihood needs a gp fitted (as one block) in this session")
        idx, th, _ = self.blocks[0]
        theta = th if theta is None else np.asarray(theta, dtype=np.float64)
        R = _sqdist(self.Xn, self.Xn)
        return -_gp_nll(theta, self._kernel(len(idx)), R, self._Yn.T.ravel(), len(self.Xn))[0]

    def predict(self, X):
        X = self._check_fitted_input(X)
        R = _sqdist((X - self.x_mean) / self.x_scale, self.Xn)
        out = np.zeros((len(X), self.n_out))
        for idx, theta, alpha in self.blocks:
            out[:, idx] = (self._kernel(len(idx)).matrix(theta, R) @ alpha).reshape(len(idx), len(X)).T
        return self.y_mean + out * self.y_scale

    def matrices(self):
        """``W``: mean Jacobian of the predictive mean over the training inputs (b x a),
        an effective linear sensitivity; ``output_covariance``: K_dd'(x, x) without
        noise (b x b, target units; zero across blocks); ``output_correlation``; and
        ``coupling``: the shared amplitudes s (b x Q) of the first block."""
        b, M = self.n_out, len(self.Xn)
        W, C = np.zeros((b, self.n_in)), np.zeros((b, b))
        R = _sqdist(self.Xn, self.Xn)
        diff = self.Xn[:, None, :] - self.Xn[None, :, :]        # (M, M, a)
        for idx, theta, alpha in self.blocks:
            kern = self._kernel(len(idx))
            base, amp, sig2 = kern.shared(theta, R)
            own = kern.own(theta, R)
            w = kern.unpack(theta)[3]
            al = alpha.reshape(len(idx), M)
            # d/dx* exp(-|x* - x_j|^2 / (2 s2)) = -(x* - x_j) / s2 * exp(...)
            wts = np.einsum("deq,deqkj,ej->dkj", amp / sig2, base, al) + own / w[:, None, None] * al[:, None, :]
            J = -np.einsum("dkj,kja->da", wts, diff) / M
            W[idx] = J * (self.y_scale[idx, None] / self.x_scale)
            C[np.ix_(idx, idx)] = kern.matrix(theta, np.zeros((1, 1)))
        C = C * np.outer(self.y_scale, self.y_scale)
        sd = np.sqrt(np.maximum(np.diag(C), 1e-300))
        coupling = self._kernel(len(self.blocks[0][0])).unpack(self.blocks[0][1])[2]
        return {"W": W, "output_covariance": C, "output_correlation": C / np.outer(sd, sd),
                "coupling": coupling}

    def _arrays(self):
        sizes = np.array([len(i) for i, _, _ in self.blocks])
        return {"x_mean": self.x_mean, "x_scale": np.array(self.x_scale), "y_mean": self.y_mean,
                "y_scale": self.y_scale, "X_train": self.Xn, "n_latent": np.array(self.n_latent),
                "block_sizes": sizes, "theta": np.concatenate([t for _, t, _ in self.blocks]),
                "alpha": np.concatenate([a for _, _, a in self.blocks])}

    @classmethod
    def _from(cls, arrays):
        reg = cls(n_latent=int(arrays["n_latent"]))
        reg.x_mean = np.asarray(arrays["x_mean"], dtype=np.float64)
        reg.x_scale = float(arrays["x_scale"])
        reg.y_mean = np.asarray(arrays["y_mean"], dtype=np.float64)
        reg.y_scale = np.asarray(arrays["y_scale"], dtype=np.float64)
        reg.Xn = np.asarray(arrays["X_train"], dtype=np.float64)
        reg.n_in = reg.Xn.shape[1]
        theta, alpha = np.asarray(arrays["theta"], float), np.asarray(arrays["alpha"], float)
        M, start, ti, ai = len(reg.Xn), 0, 0, 0
        for bk in np.asarray(arrays["block_sizes"], dtype=int):
            n_t = reg._kernel(bk).n_params()
            reg.blocks.append((np.arange(start, start + bk), theta[ti:ti + n_t], alpha[ai:ai + bk * M]))
            start, ti, ai = start + bk, ti + n_t, ai + bk * M
        if ti != len(theta) or ai != len(alpha) or start != len(reg.y_mean):
            raise ModelError("corrupt mapping file: gp block sizes do not match the stored parameters")
        reg.theta_ = reg.blocks[0][1] if len(reg.blocks) == 1 else None
        return reg


class CoregionalGP(Regressor):
    """Multi-output GP over ALL outputs of a part jointly: the intrinsic coregionalisation
    model (ICM), exact (the ``gp`` method; docs/MAPPING.md).

    ``cov(f_d(x), f_e(x')) = B_de k(x, x')`` with ``k`` a squared exponential of length
    ``ell`` on the normalised inputs and ``B = W W^T + diag(kappa)`` (``W``: ``b x Q``
    shared amplitudes, ``kappa``: each output's own variance), plus per-output noise
    ``delta_d``.  This is the convolution-process covariance of :class:`ConvolutionGP`
    with the output smoothing kernels' widths tied (every output sees the latent processes
    through one input kernel); in exchange the ``(M b) x (M b)`` covariance
    ``B (x) K + diag(delta) (x) I`` is handled exactly through two small
    eigendecompositions, ``K = V S V^T`` (``M x M``) and
    ``D^-1/2 B D^-1/2 = U L U^T`` (``b x b``):

        log|C| = M sum log delta + sum_id log(1 + L_d S_i),
        y^T C^-1 y = sum_id (V^T Y D^-1/2 U)_id^2 / (1 + L_d S_i),

    so one likelihood costs ``O(M^3 + b^3)`` and all the demo's ~10 outputs of a face part
    (``M b`` ~ 1000 joint rows) are one GP, trained in about a second.  Hyperparameters
    ``(log ell, W, log kappa, log delta)`` by maximum marginal likelihood (L-BFGS-B; the
    eigendecomposition of ``K`` is reused by every step that keeps ``ell``).

    Parameters
    ----------
    rank : int or None
        Q, the rank of the shared part of ``B`` (None: ``b``, a full coregionalisation).
    max_iter : int
        L-BFGS-B iterations (0 with ``init``: keep those hyperparameters, posterior only).
    prior : (b, a) ndarray, optional
        A linear mean function ``x W0^T`` (e.g. Theobald's map): the GP models the residual.
    init : ndarray, optional
        Starting hyperparameters (``theta_`` of another fit).
    independent : bool
        No shared part (``W = 0``, ``B`` diagonal): independent GPs, one per output, that
        share the input length scale: the baseline showing what the coupling gains.
    select : bool
        With ``groups`` (the pairs' target frames), fit both the coupled and the independent
        model and keep the one with the lower leave-one-group-out error (``coupled_`` says
        which): the marginal likelihood always prefers the coupling, but with ~100 pairs
        reusing ~36 target frames a full ``B`` over 27 upper-face outputs fits the repeated
        targets and predicts held-out frames worse (docs/MAPPING.md).
    """

    _cache: Any = None  # (ell, eigendecomposition of the input kernel, ...) of the last length scale

    method = "gp"

    def __init__(self, rank=None, max_iter: int = 100, prior=None, seed: int = 0, init=None,
                 independent: bool = False, select: bool = True):
        super().__init__()
        self.select = bool(select)
        self.rank, self.max_iter, self.seed = rank, max_iter, seed
        self.independent = bool(independent)
        self.shared_start = 0.8
        self.init = None if init is None else np.asarray(init, dtype=np.float64).ravel()
        self.prior = None if prior is None else _as_matrix(prior, "prior W0")

    # ---------------------------------------------------------------- likelihood
    def _unpack(self, theta):
        b, Q = self.n_out, self._Q
        ell = np.exp(theta[0])
        W = theta[1:1 + b * Q].reshape(b, Q)
        kappa = np.exp(theta[1 + b * Q:1 + b * Q + b])
        delta = np.exp(theta[1 + b * Q + b:])
        return ell, W, kappa, delta

    def _eig_k(self, ell):
        key = float(ell)
        if self._cache is None or self._cache[0] != key:
            K = np.exp(-self._R / (2 * ell ** 2))
            S, V = np.linalg.eigh(K)
            # diag(V^T dK/dlog(ell) V), for the length scale's gradient.
            P = V.T @ (K * self._R / ell ** 2) @ V
            self._cache = (key, np.maximum(S, 0.0), V, V.T @ self._Yn, K, np.diag(P).copy(), K * self._R / ell ** 2)
        return self._cache[1:]

    def _nll(self, theta):
        return self._nll_grad(theta)[0]

    def _nll_grad(self, theta):
        """Negative log marginal likelihood and its analytic gradient (docs/MAPPING.md)."""
        ell, W, kappa, delta = self._unpack(theta)
        S, V, VtY, K, Pdiag, P = self._eig_k(ell)
        B = W @ W.T + np.diag(kappa)
        di = 1 / np.sqrt(delta)
        L, U = np.linalg.eigh(B * np.outer(di, di))
        L = np.maximum(L, 0.0)
        M, b = len(S), self.n_out
        den = 1 + S[:, None] * L[None, :]                      # (M, b): 1 + s_i l_f
        Z = (VtY * di) @ U / den
        nll = float(0.5 * (Z * Z * den).sum() + 0.5 * (M * np.log(delta).sum() + np.log(den).sum())
                    + 0.5 * M * b * np.log(2 * np.pi))
        A = (V @ Z @ U.T) * di                                  # C^-1 y as (M, b)
        Ut = U * di[:, None]                                    # D^-1/2 U
        om = 1 / den
        # dNLL/dB = (G - A^T K A) / 2, G_de = tr(C^-1_de K) = sum_f Ut_df Ut_ef sum_i s_i om_if
        G = (Ut * (S @ om)) @ Ut.T
        dB = 0.5 * (G - A.T @ K @ A)
        g_W = 2 * dB @ W
        g_kappa = np.diag(dB) * kappa
        # dNLL/d delta_d = (tr(C^-1_dd) - |a_d|^2) / 2
        g_delta = 0.5 * ((Ut ** 2) @ om.sum(0) - (A ** 2).sum(0)) * delta
        # dNLL/d log ell = (sum_f l_f q_f - tr(B A^T P A)) / 2, q_f = sum_i om_if (V^T P V)_ii
        g_ell = 0.5 * (L @ (Pdiag @ om) - np.sum(B * (A.T @ P @ A)))
        return nll, np.concatenate([[g_ell], g_W.ravel(), g_kappa, g_delta])

    def fit(self, X, Y, groups=None):
        """Learn hyperparameters and the posterior (``groups``: see ``select``)."""
        if self.select and groups is not None and self.init is None and not self.independent:
            X, Y = _check_pairs(X, Y)
            opts = dict(rank=self.rank, max_iter=self.max_iter, prior=self.prior, seed=self.seed, select=False)
            fits = [CoregionalGP(**opts).fit(X, Y), CoregionalGP(independent=True, **opts).fit(X, Y)]
            errs = [f._logo_rmse(X, Y, groups) for f in fits]
            best = fits[int(np.argmin(errs))]
            self.__dict__.update(best.__dict__)
            self.select, self.logo_rmse_ = True, {"coupled": errs[0], "independent": errs[1]}
            return self
        X, Y = _check_pairs(X, Y)
        self.n_in, self.n_out = X.shape[1], Y.shape[1]
        if self.prior is not None:
            if self.prior.shape != (Y.shape[1], X.shape[1]):
                raise ModelError(f"prior W0 is {self.prior.shape}, the pairs need {(Y.shape[1], X.shape[1])}")
            Y = Y - X @ self.prior.T
        self.x_mean = X.mean(0)
        self.x_scale = float(np.sqrt(((X - self.x_mean) ** 2).sum(1).mean())) or 1.0
        self.y_mean, self.y_scale = Y.mean(0), Y.std(0)
        self.y_scale[self.y_scale <= 0] = 1.0
        self.Xn = (X - self.x_mean) / self.x_scale
        self._Yn = (Y - self.y_mean) / self.y_scale
        self._R = _sqdist(self.Xn, self.Xn)
        self._cache = None
        b = self.n_out
        self._Q = Q = 0 if self.independent else (b if self.rank is None else max(1, min(int(self.rank), b)))
        # Start: 80 % of the output covariance shared (its leading Q eigenvectors), the rest
        # each output's own, a fifth as noise; unit length scale (inputs have unit RMS norm).
        ev, E = np.linalg.eigh(np.atleast_2d(np.cov(self._Yn.T, bias=True)))
        ev, E = ev[::-1], E[:, ::-1]
        W0 = E[:, :Q] * np.sqrt(np.maximum(self.shared_start * ev[:Q], 1e-4))
        kappa0 = np.maximum(0.8 * np.diag(np.cov(self._Yn.T, bias=True)) - (W0 ** 2).sum(1), 0.05)
        theta0 = np.concatenate([[0.0], W0.ravel(), np.log(kappa0), np.log(np.full(b, 0.2))])
        bounds = ([(np.log(0.05), np.log(20.0))] + [(-10.0, 10.0)] * (b * Q)
                  + [(np.log(1e-4), np.log(10.0))] * b + [(np.log(1e-4), np.log(10.0))] * b)
        if self.init is not None:
            if len(self.init) != len(theta0):
                raise ModelError(f"gp init has {len(self.init)} hyperparameters, this gp needs {len(theta0)}")
            theta0 = self.init
        if self.max_iter > 0:
            import scipy.optimize

            # 100 x 100 eigendecompositions: BLAS threads cost more than they give here.
            with single_threaded_blas():
                res = scipy.optimize.minimize(self._nll_grad, theta0, jac=True, method="L-BFGS-B", bounds=bounds,
                                              options={"maxiter": self.max_iter})
            theta = res.x
        else:
            theta = theta0
        self.theta_ = theta
        self.nll_ = self._nll(theta)
        ell, W, kappa, delta = self._unpack(theta)
        self.ell_, self.B_, self.delta_ = float(ell), W @ W.T + np.diag(kappa), delta
        self.A_ = self._solve(self._Yn)
        self._cache = None
        return self

    @property
    def coupled_(self) -> bool:
        return not self.independent

    def _logo_rmse(self, X, Y, groups) -> float:
        """RMSE (parameter units) of leave-one-group-out predictions at these hyperparameters."""
        groups = np.asarray(groups)
        sq, n = 0.0, 0
        for g in np.unique(groups):
            out = groups == g
            if out.all() or (~out).sum() < MIN_PAIRS:
                continue
            h = CoregionalGP(rank=self.rank, prior=self.prior, init=self.theta_, max_iter=0,
                             independent=self.independent, select=False).fit(X[~out], Y[~out])
            sq += float(((h.predict(X[out]) - Y[out]) ** 2).sum())
            n += int(out.sum())
        return float(np.sqrt(sq / max(n, 1)))

    def _solve(self, Yn):
        """``C^-1 vec(Yn)`` as an ``(M, b)`` matrix, through the two eigendecompositions."""
        S, V = self._eig_k(self.ell_)[:2]
        di = 1 / np.sqrt(self.delta_)
        L, U = np.linalg.eigh(self.B_ * np.outer(di, di))
        Z = ((V.T @ Yn) * di) @ U / (1 + S[:, None] * np.maximum(L, 0)[None, :])
        return (V @ Z @ U.T) * di

    def log_marginal_likelihood(self, theta=None) -> float:
        if getattr(self, "_R", None) is None:
            raise ModelError("log_marginal_likelihood needs a gp fitted in this session")
        self._cache = None
        return -self._nll(self.theta_ if theta is None else np.asarray(theta, float))

    def predict(self, X):
        X = self._check_fitted_input(X)
        Kx = np.exp(-_sqdist((X - self.x_mean) / self.x_scale, self.Xn) / (2 * self.ell_ ** 2))
        out = self.y_mean + (Kx @ self.A_ @ self.B_.T) * self.y_scale
        if self.prior is not None:
            out = out + X @ self.prior.T
        return out

    def matrices(self):
        """``W``: mean Jacobian of the predictive mean over the training inputs (b x a);
        ``output_covariance`` (B in target units), ``output_correlation``."""
        K = np.exp(-_sqdist(self.Xn, self.Xn) / (2 * self.ell_ ** 2))
        diff = self.Xn[:, None, :] - self.Xn[None, :, :]                 # (M, M, a)
        G = self.A_ @ self.B_.T                                          # (M, b)
        J = -np.einsum("kj,kja,jd->da", K, diff, G) / (self.ell_ ** 2 * len(self.Xn))
        W = J * (self.y_scale[:, None] / self.x_scale)
        if self.prior is not None:
            W = W + self.prior
        C = self.B_ * np.outer(self.y_scale, self.y_scale)
        sd = np.sqrt(np.maximum(np.diag(C), 1e-300))
        return {"W": W, "output_covariance": C, "output_correlation": C / np.outer(sd, sd)}

    def _arrays(self):
        a = {"kind": np.array("icm"), "independent": np.array(self.independent), "x_mean": self.x_mean,
             "x_scale": np.array(self.x_scale),
             "y_mean": self.y_mean, "y_scale": self.y_scale, "X_train": self.Xn, "ell": np.array(self.ell_),
             "B": self.B_, "delta": self.delta_, "A": self.A_, "theta": self.theta_}
        if self.prior is not None:
            a["prior"] = self.prior
        return a

    @classmethod
    def _from(cls, arrays):
        if "kind" not in arrays:  # a file of the earlier block-wise convolution gp
            return ConvolutionGP._from(arrays)
        reg = cls(prior=arrays["prior"] if "prior" in arrays else None, independent=bool(arrays["independent"]))
        reg.x_mean = np.asarray(arrays["x_mean"], float)
        reg.x_scale = float(arrays["x_scale"])
        reg.y_mean, reg.y_scale = np.asarray(arrays["y_mean"], float), np.asarray(arrays["y_scale"], float)
        reg.Xn = np.asarray(arrays["X_train"], float)
        reg.ell_, reg.B_ = float(arrays["ell"]), np.asarray(arrays["B"], float)
        reg.delta_, reg.A_ = np.asarray(arrays["delta"], float), np.asarray(arrays["A"], float)
        reg.theta_ = np.asarray(arrays["theta"], float)
        b = len(reg.y_mean)
        if reg.B_.shape != (b, b) or reg.A_.shape != (len(reg.Xn), b):
            raise ModelError("corrupt mapping file: gp B / A do not match the outputs")
        return reg


class IndependentGP(Regressor):
    """Baseline: one scikit-learn GaussianProcessRegressor per output
    (Constant * RBF + White), same input/output normalisation as :class:`ConvolutionGP`;
    what the paper calls multi-kriging, blind to dependencies between outputs."""

    method = "independent_gp"

    def __init__(self, restarts: int = 1, seed: int = 0):
        super().__init__()
        self.restarts, self.seed = restarts, seed

    @staticmethod
    def _base_kernel():
        from sklearn.gaussian_process.kernels import RBF, ConstantKernel, WhiteKernel
        return ConstantKernel(1.0, (1e-3, 1e3)) * RBF(1.0, (1e-2, 1e2)) + WhiteKernel(0.1, (1e-6, 10.0))

    def fit(self, X, Y, groups=None):
        from sklearn.gaussian_process import GaussianProcessRegressor
        X, Y = _check_pairs(X, Y)
        self.n_in, self.n_out = X.shape[1], Y.shape[1]
        self.x_mean = X.mean(0)
        self.x_scale = float(np.sqrt(((X - self.x_mean) ** 2).sum(1).mean())) or 1.0
        self.y_mean, self.y_scale = Y.mean(0), Y.std(0)
        self.y_scale[self.y_scale <= 0] = 1.0
        self.Xn, self.Yn = (X - self.x_mean) / self.x_scale, (Y - self.y_mean) / self.y_scale
        self.gps = [GaussianProcessRegressor(self._base_kernel(), n_restarts_optimizer=self.restarts,
                                             random_state=self.seed).fit(self.Xn, self.Yn[:, d])
                    for d in range(self.n_out)]
        return self

    def predict(self, X):
        X = self._check_fitted_input(X)
        Xs = (X - self.x_mean) / self.x_scale
        return self.y_mean + np.column_stack([g.predict(Xs) for g in self.gps]) * self.y_scale

    def matrices(self):
        return {"W": np.zeros((self.n_out, self.n_in)), "output_covariance": np.diag(self.y_scale ** 2)}

    def _arrays(self):
        return {"x_mean": self.x_mean, "x_scale": np.array(self.x_scale), "y_mean": self.y_mean,
                "y_scale": self.y_scale, "X_train": self.Xn, "Y_train": self.Yn,
                "thetas": np.stack([g.kernel_.theta for g in self.gps])}

    @classmethod
    def _from(cls, arrays):
        from sklearn.gaussian_process import GaussianProcessRegressor
        reg = cls()
        reg.x_mean = np.asarray(arrays["x_mean"], dtype=np.float64)
        reg.x_scale = float(arrays["x_scale"])
        reg.y_mean = np.asarray(arrays["y_mean"], dtype=np.float64)
        reg.y_scale = np.asarray(arrays["y_scale"], dtype=np.float64)
        reg.Xn, reg.Yn = np.asarray(arrays["X_train"], float), np.asarray(arrays["Y_train"], float)
        # Refitting with the stored hyperparameters and no optimiser reproduces the posterior exactly.
        reg.gps = [GaussianProcessRegressor(cls._base_kernel().clone_with_theta(th), optimizer=None)
                   .fit(reg.Xn, reg.Yn[:, d]) for d, th in enumerate(np.asarray(arrays["thetas"], float))]
        return reg


# ----------------------------------------------------------------------------- factory
_CLASSES: dict[str, type[Regressor]] = {
    "ridge": RidgeRegressor, "sparse": SparseRegressor, "mean": MeanRegressor, "theobald": TheobaldRegressor,
    "gp": CoregionalGP, "convolution_gp": ConvolutionGP, "independent_gp": IndependentGP}


def make_regressor(method: str, **options) -> Regressor:
    """A new, unfitted regressor.

    Parameters
    ----------
    method : {"theobald", "ridge", "sparse", "gp", "independent_gp", "mean"}
    **options
        ``ridge`` / ``sparse``: ``lam`` (fixed lambda in the paper's units; default
        None = cross-validate), ``n_splits``.  ``gp``: ``n_latent``, ``restarts``,
        ``max_iter``, ``init``, ``seed``, ``max_joint``.  ``theobald``: ``W``.
        ``independent_gp``: ``restarts``, ``seed``.
    """
    if method not in _CLASSES:
        raise ModelError(f"unknown mapping method {method!r}; choose one of {', '.join(METHODS)}")
    try:
        return _CLASSES[method](**options)
    except TypeError as e:
        raise ModelError(f"bad option for the {method} mapping: {e}") from None


#: Methods and parts whose penalty pulls towards Theobald's map (``prior``) instead of 0.
PRIOR_METHODS = ("ridge", "sparse", "gp")
PRIOR_PARTS = ("upper", "lower")


def shape_prior_options(method: str, part: str, theobald=None) -> dict:
    """``{"prior": W0}`` for a learnt linear shape mapping, else ``{}``.

    The pairs of an automatic correspondence follow the source's lip opening closely
    (r 0.99 across the demo's 100 pairs) but its mouth width and chin much less (0.58,
    0.48): a penalty towards 0 then shrinks exactly those directions to the target's mean
    and the transferred mouth stops rounding and spreading.  Pulling towards Theobald's
    map (which carries the source's deviation geometrically, METHOD §5) keeps them where
    the pairs say little (docs/MAPPING.md).
    """
    if theobald is None or method not in PRIOR_METHODS or part not in PRIOR_PARTS:
        return {}
    return {"prior": np.asarray(theobald[part], dtype=np.float64)}


def resolve_method(method: str, part: str, gp_texture: bool = False) -> str:
    """The method actually used for one parameter set (METHOD.md §5).

    The paper learns ``gp`` for shape only (§5.1): for ``part == "texture"`` a
    ``gp`` request falls back to ``sparse`` unless ``gp_texture`` is True.
    ``part`` is one of "upper", "lower", "texture".
    """
    if part not in ("upper", "lower", "texture"):
        raise ModelError(f"unknown parameter set {part!r}: upper, lower or texture")
    if method == "gp" and part == "texture" and not gp_texture:
        return "sparse"
    return method


# ----------------------------------------------------------------------------- evaluation
def rmse(pred, true) -> float:
    """Root mean square over every element of ``pred - true``."""
    pred, true = np.asarray(pred, dtype=np.float64), np.asarray(true, dtype=np.float64)
    if pred.shape != true.shape:
        raise ModelError(f"rmse: shapes differ, {pred.shape} vs {true.shape}")
    return float(np.sqrt(np.mean((pred - true) ** 2)))


def point_rmse(pred, true) -> float:
    """RMS Euclidean distance between corresponding points (..., 2): sqrt(2) x :func:`rmse`."""
    pred, true = np.asarray(pred, dtype=np.float64), np.asarray(true, dtype=np.float64)
    if pred.shape != true.shape or pred.shape[-1] != 2:
        raise ModelError(f"point_rmse: need equal (..., 2) arrays, got {pred.shape} and {true.shape}")
    return float(np.sqrt(np.mean(((pred - true) ** 2).sum(-1))))


def _id_codes(ids, what: str):
    try:
        clips = [str(c) for c, _ in ids]
        index = np.array([int(i) for _, i in ids])
    except (TypeError, ValueError) as e:
        raise ModelError(f"{what} must be (clip, index) pairs: {e}") from None
    _, code = np.unique(clips, return_inverse=True)
    return code, index


def frame_groups(frame_ids, what: str = "frame ids") -> np.ndarray:
    """Cross-validation group codes of frames: equal for equal ``(clip, index)``.

    The codes are dense integers in the order of the sorted ids, so they are the
    same in every process.  (The built-in hash of a frame id is not: Python salts string
    hashes per process, and GroupKFold breaks ties between groups of equal size by
    their code, so salted codes moved the folds and the chosen lambdas.)

    Parameters
    ----------
    frame_ids : sequence of (clip, index)
    what : str
        Named in the error message.

    Returns
    -------
    (M,) ndarray of int
    """
    clip, index = _id_codes(frame_ids, what)
    if not len(index):
        return np.zeros(0, dtype=np.int64)
    _, code = np.unique(np.column_stack([clip, index]), axis=0, return_inverse=True)
    return code.reshape(-1).astype(np.int64)


def loo_exclusion_masks(source_ids, target_ids, window: int = 2) -> np.ndarray:
    """Which pairs leave the training set when each pair is held out (METHOD.md §7).

    Parameters
    ----------
    source_ids, target_ids : sequence of (clip, index)
        The source and target frame of each of the M pairs.
    window : int
        Source frames of the same clip within this many frames are excluded too.

    Returns
    -------
    (M, M) bool ndarray
        ``mask[i, j]`` is True when pair j must not be trained on while pair i is
        held out: j == i, j shares i's target frame, or j's source frame is in i's
        source clip within ``window`` frames.
    """
    if len(source_ids) != len(target_ids):
        raise ModelError(f"{len(source_ids)} source ids but {len(target_ids)} target ids")
    sc, si = _id_codes(source_ids, "source ids")
    tc, ti = _id_codes(target_ids, "target ids")
    same_target = (tc[:, None] == tc[None, :]) & (ti[:, None] == ti[None, :])
    near_source = (sc[:, None] == sc[None, :]) & (np.abs(si[:, None] - si[None, :]) <= window)
    return same_target | near_source


@dataclass
class LooResult:
    """Leave-one-out outcome.

    Attributes
    ----------
    predictions : (M, b) ndarray
        Each pair's target parameters predicted without it (and its excluded neighbours).
    rmse : float
        Over all pairs: in reconstructed units when ``reconstruct`` was given, else
        in parameter units.
    per_pair : (M,) ndarray
        The same RMSE for each held-out pair.
    n_train : (M,) ndarray of int
        Training pairs left for each held-out pair.
    """

    predictions: np.ndarray
    rmse: float
    per_pair: np.ndarray
    n_train: np.ndarray


def leave_one_out(method: str, X, Y, source_ids, target_ids, reconstruct=None, *, window: int = 2,
                  gp_hyper: str = "fixed", progress=None, **options) -> LooResult:
    """Leave-one-out over the pairs with exclusion (METHOD.md §7, paper §5.1).

    For each pair i a fresh regressor is fitted on the pairs that
    :func:`loo_exclusion_masks` leaves, and predicts pair i.  Inside each fit,
    lambda is cross-validated with the pairs grouped by target frame, so that one
    target frame is never on both sides of an inner fold.  For ``gp`` with
    ``gp_hyper="fixed"`` (default, to bound runtime) the hyperparameters are learnt
    once on all pairs and each held-out fit recomputes only the posterior: the
    held-out pair has a (small) say in ~5b hyperparameters, which flatters gp
    slightly; ``gp_hyper="refit"`` re-optimises them for every held-out pair
    (M full GP fits: minutes).

    Parameters
    ----------
    method : str
        A method of :func:`make_regressor` (``options`` are passed to it).
    X, Y : (M, a), (M, b) array_like
    source_ids, target_ids : sequence of (clip, index)
    reconstruct : callable, optional
        ``reconstruct(params (K, b)) -> values (K, ...)`` (e.g. target shape points or
        texture intensities through the target model's basis); the RMSE is then
        measured on its output.
    window : int
        Source-frame exclusion window.
    gp_hyper : {"fixed", "refit"}
        See above; only used for ``gp``.
    progress : callable, optional
        ``progress(done, total)``.
    """
    X, Y = _check_pairs(X, Y)
    M = len(X)
    if gp_hyper not in ("fixed", "refit"):
        raise ModelError(f"gp_hyper must be 'fixed' or 'refit', got {gp_hyper!r}")
    if len(source_ids) != M:
        raise ModelError(f"{len(source_ids)} pair ids for {M} pairs")
    excl = loo_exclusion_masks(source_ids, target_ids, window)
    groups = frame_groups(target_ids, "target ids")
    if method == "convolution_gp" and gp_hyper == "fixed":
        full = make_regressor(method, **options).fit(X, Y)
        assert isinstance(full, ConvolutionGP)
        # Every held-out fit keeps the full fit's output blocks and hyperparameters.
        options = dict(options, init=[th for _, th, _ in full.blocks],
                       split=[idx for idx, _, _ in full.blocks], max_iter=0)
    elif method == "gp" and gp_hyper == "fixed":
        full = make_regressor(method, **options).fit(X, Y, groups=groups)
        assert isinstance(full, CoregionalGP)
        options = dict(options, init=full.theta_, max_iter=0, independent=full.independent)
    pred = np.zeros_like(Y)
    n_train = np.zeros(M, dtype=int)
    for i in range(M):
        keep = ~excl[i]
        n_train[i] = keep.sum()
        if n_train[i] < MIN_PAIRS:
            raise ModelError(f"leave-one-out: holding out pair {i} leaves {n_train[i]} pairs "
                             f"(fewer than {MIN_PAIRS}); add pairs with other target frames")
        reg = make_regressor(method, **options).fit(X[keep], Y[keep], groups=groups[keep])
        pred[i] = reg.predict(X[i:i + 1])[0]
        if progress is not None:
            progress(i + 1, M)
    if reconstruct is not None:
        a, b = np.asarray(reconstruct(pred), float), np.asarray(reconstruct(Y), float)
        if a.shape != b.shape or len(a) != M:
            raise ModelError(f"reconstruct must map (M, b) parameters to (M, ...) values, got {a.shape}")
        diff = (a - b).reshape(M, -1)
    else:
        diff = pred - Y
    per_pair = np.sqrt((diff ** 2).mean(1))
    return LooResult(pred, float(np.sqrt((diff ** 2).mean())), per_pair, n_train)
