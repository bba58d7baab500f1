"""Evaluating a mapping method: leave-one-out with exclusion (METHOD.md §7, paper §5.1).

:func:`leave_one_out` holds out each pair in turn, with the pairs that share its target
frame or sit within ``window`` source frames of it; :func:`rmse` / :func:`point_rmse`
are the error measures.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from aamcore.errors import ModelError
from aamcore.mapping.base import MIN_PAIRS, _check_pairs, _id_codes, frame_groups, make_regressor
from aamcore.mapping.gp import ConvolutionGP, CoregionalGP

__all__ = ["rmse", "point_rmse", "loo_exclusion_masks", "LooResult", "leave_one_out"]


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
