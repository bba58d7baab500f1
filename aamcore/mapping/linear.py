"""Learnt linear mappings: ``ridge`` (Eq. 2-3), ``sparse`` (Eq. 5), and the ``mean`` predictor.

Learnt linear methods centre X and Y (an intercept); their lambda is chosen by
cross-validation on the pairs (docs/MAPPING.md).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from aamcore.errors import ModelError
from aamcore.mapping.base import Regressor, _as_matrix, _check_pairs

__all__ = ["RidgeRegressor", "SparseRegressor", "MeanRegressor"]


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
