"""Theobald et al. (2007): the geometric map between two models (needs no pairs),
and its use as the prior the learnt shape mappings are pulled towards (docs/MAPPING.md)."""

from __future__ import annotations

from typing import Any

import numpy as np

from aamcore.errors import AamError, ModelError
from aamcore.mapping.base import Regressor, _as_matrix

__all__ = ["theobald_shape_map", "theobald_texture_map", "TheobaldRegressor", "PRIOR_METHODS", "PRIOR_PARTS",
           "shape_prior_options"]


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
