"""Temporal-dynamics signals of a face track (METHOD.md §7; paper §5.2, Fig. 8b).

Three per-frame signals, measured on the similarity-normalised shape
(:func:`aamcore.correspondence.expression.normalise_shape`: outer eye corners at ``(±0.5, 0)``, so the unit
is the outer-eye-corner distance and head pose and camera distance are gone):

- ``eye``: eye opening, the mean of the four upper-lower lid distances 37-41, 38-40, 43-47,
  44-46 (both eyes);
- ``lip``: inner-lip opening, the mean of 61-67, 62-66, 63-65;
- ``chin``: chin to nose tip, 8-30.

:func:`correlations` compares a source track with its transfer (Pearson ``r`` per signal).
"""

from __future__ import annotations

import numpy as np

from aamcore.correspondence.expression import normalise_shape
from aamcore.errors import AamError

__all__ = ["SIGNALS", "signals", "pearson", "correlations"]

#: Signal names and the point pairs whose mean distance each one is.
SIGNALS = {
    "eye": ((37, 41), (38, 40), (43, 47), (44, 46)),
    "lip": ((61, 67), (62, 66), (63, 65)),
    "chin": ((8, 30),),
}


def signals(points) -> dict:
    """Per-frame eye opening, lip opening and chin-to-nose distance.

    Parameters
    ----------
    points : array_like, shape (N, 68, 2)
        Landmarks of N frames (pixels, any pose); NaN frames give NaN.

    Returns
    -------
    dict
        ``{"eye", "lip", "chin"}`` -> ``(N,)`` float arrays, in outer-eye-corner units.
    """
    p = np.asarray(points, dtype=np.float64)
    if p.ndim == 2:
        p = p[None]
    if p.ndim != 3 or p.shape[1:] != (68, 2):
        raise AamError(f"points must be (N, 68, 2), got {np.shape(points)}")
    q = normalise_shape(p)
    out = {}
    for name, pairs in SIGNALS.items():
        a, b = np.array(pairs).T
        out[name] = np.linalg.norm(q[:, a] - q[:, b], axis=-1).mean(1)
    return out


def pearson(x, y) -> float:
    """Pearson correlation of two series over the frames where both are finite.

    NaN when fewer than 3 such frames, or when either series is constant there (a
    constant transfer carries no dynamics: it must not score as perfect or as zero).
    """
    x, y = np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64)
    ok = np.isfinite(x) & np.isfinite(y)
    if ok.sum() < 3:
        return float("nan")
    x, y = x[ok] - x[ok].mean(), y[ok] - y[ok].mean()
    den = np.sqrt((x * x).sum() * (y * y).sum())
    scale = max(np.abs(x).max(), np.abs(y).max(), 1e-300)
    if not den > 1e-12 * scale * scale * len(x):
        return float("nan")
    return float(np.clip((x * y).sum() / den, -1.0, 1.0))


def correlations(source_points, result_points) -> dict:
    """Pearson ``r`` between source and transferred signals, frame by frame.

    Parameters
    ----------
    source_points, result_points : (N, 68, 2) array_like
        The source track and the transferred target's shapes, one per output frame.

    Returns
    -------
    dict
        ``{"lip_r", "eye_r", "chin_r"}`` (float; NaN where undefined).
    """
    a, b = signals(source_points), signals(result_points)
    if len(a["lip"]) != len(b["lip"]):
        raise AamError(f"source has {len(a['lip'])} frames but the result {len(b['lip'])}")
    return {f"{k}_r": pearson(a[k], b[k]) for k in ("lip", "eye", "chin")}
