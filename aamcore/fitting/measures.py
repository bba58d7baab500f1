"""Fitting-accuracy measures (METHOD §7): normalised mean error and its summary."""

from __future__ import annotations

import numpy as np

#: Outer eye corners of the iBUG 68 markup, the normalising distance of the NME.
OUTER_EYE_CORNERS = (36, 45)


def nme(points: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """Mean point-to-point error divided by the outer-eye-corner distance of the reference.

    Parameters
    ----------
    points, reference : (..., 68, 2) ndarray
        Fitted and reference landmarks (one frame or many).

    Returns
    -------
    float or ndarray
        NME per frame (shape ``points.shape[:-2]``); NaN where either is missing.
    """
    points = np.asarray(points, dtype=np.float64)
    reference = np.asarray(reference, dtype=np.float64)
    a, b = OUTER_EYE_CORNERS
    d = np.linalg.norm(points - reference, axis=-1).mean(-1)
    iod = np.linalg.norm(reference[..., a, :] - reference[..., b, :], axis=-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        return d / iod


def summary(errors, ids=None) -> dict:
    """Mean, median, 95th percentile, max and worst frame of per-frame errors (NaN ignored).

    Parameters
    ----------
    errors : (N,) array
    ids : sequence, optional
        A label per frame (e.g. ``"clip:index"``) to name the worst one.
    """
    e = np.asarray(errors, dtype=np.float64).ravel()
    ok = np.isfinite(e)
    if not ok.any():
        return {"frames": 0, "mean": None, "median": None, "p95": None, "max": None, "worst": None}
    v = e[ok]
    worst = int(np.flatnonzero(ok)[v.argmax()])
    return {"frames": int(ok.sum()), "mean": float(v.mean()), "median": float(np.median(v)),
            "p95": float(np.percentile(v, 95)), "max": float(v.max()),
            "worst": (ids[worst] if ids is not None else worst)}
