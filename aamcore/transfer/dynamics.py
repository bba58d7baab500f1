"""Temporal-dynamics signals of a face track (METHOD.md §7; paper §5.2, Fig. 8b).

Three per-frame signals, measured on the similarity-normalised shape
(:func:`aamcore.correspondence.expression.normalise_shape`: outer eye corners at ``(±0.5, 0)``, so the unit
is the outer-eye-corner distance and head pose and camera distance are gone):

- ``eye``: eye opening, the mean of the four upper-lower lid distances 37-41, 38-40, 43-47,
  44-46 (both eyes);
- ``lip``: inner-lip opening, the mean of 61-67, 62-66, 63-65;
- ``chin``: chin to nose tip, 8-30.

:func:`correlations` compares a source track with its transfer (Pearson ``r`` per signal).
Two more signals (:data:`EXTRA_SIGNALS`, ``signals(points, extra=True)``) and
:func:`blink_closure` serve the quality measures that judge a transfer from outside
(``benchmarks/transfer_quality.py`` and its tests): ``width``, mouth width 48-54, and
``brow``, the brow middles 19 / 24 to the centre of their eye (36-41 / 42-47).
"""

from __future__ import annotations

import numpy as np

from aamcore.correspondence.expression import normalise_shape
from aamcore.errors import AamError

__all__ = ["SIGNALS", "EXTRA_SIGNALS", "signals", "blink_closure", "pearson", "correlations", "signal_ranges"]

#: Signal names and the point pairs whose mean distance each one is.
SIGNALS = {
    "eye": ((37, 41), (38, 40), (43, 47), (44, 46)),
    "lip": ((61, 67), (62, 66), (63, 65)),
    "chin": ((8, 30),),
}
#: What ``signals(points, extra=True)`` adds.
EXTRA_SIGNALS = ("width", "brow")


def signals(points, extra: bool = False) -> dict:
    """Per-frame eye opening, lip opening and chin-to-nose distance.

    Parameters
    ----------
    points : array_like, shape (N, 68, 2)
        Landmarks of N frames (pixels, any pose); NaN frames give NaN.
    extra : bool
        Also the :data:`EXTRA_SIGNALS`: mouth width and brow raise.

    Returns
    -------
    dict
        ``{"eye", "lip", "chin"}`` (and ``"width"``, ``"brow"`` with ``extra``) -> ``(N,)``
        float arrays, in outer-eye-corner units.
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
    if extra:
        out["width"] = np.linalg.norm(q[:, 48] - q[:, 54], axis=-1)
        eye_r, eye_l = q[:, 36:42].mean(1), q[:, 42:48].mean(1)
        out["brow"] = (np.linalg.norm(q[:, 19] - eye_r, axis=-1) + np.linalg.norm(q[:, 24] - eye_l, axis=-1)) / 2
    return out


def signal_ranges(points, percentiles=(5, 95)) -> dict:
    """How far each signal of :func:`signals` moves over a set of frames.

    Parameters
    ----------
    points : array_like, shape (N, 68, 2)
        Landmarks; frames that are not finite are left out.
    percentiles : (float, float)
        The range's ends (the 5th and 95th by default: one stray fit does not widen it).

    Returns
    -------
    dict
        ``{"eye", "lip", "chin", "width", "brow"}`` -> ``(low, high)`` floats in
        outer-eye-corner units; ``(nan, nan)`` without a finite frame.
    """
    out = {}
    for k, v in signals(points, extra=True).items():
        v = v[np.isfinite(v)]
        out[k] = tuple(float(x) for x in np.percentile(v, percentiles)) if len(v) else (float("nan"),) * 2
    return out


def blink_closure(eye) -> float:
    """How far the eyes close over a clip: ``1 - min / median`` of the eye opening.

    Parameters
    ----------
    eye : array_like, shape (N,)
        The ``"eye"`` signal of :func:`signals`; frames that are not finite are left out.

    Returns
    -------
    float
        0 for eyes that never close more than their typical opening, towards 1 for a full
        blink.
    """
    e = np.asarray(eye, dtype=np.float64)
    e = e[np.isfinite(e)]
    return float(1 - e.min() / np.median(e))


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
