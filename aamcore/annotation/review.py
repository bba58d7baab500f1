"""Worst-first order of tracked frames: what the user should check next.

A lost frame (no fit the tracker trusts) comes first, then the frames by fit score
(``Track.score``: residual against the model's leave-one-out residual and the shape's
distance in sigma; ``benchmarks/wild_score.py``: ROC AUC 0.91 for NME > 0.05).  Annotated
frames are never proposed.
"""

from __future__ import annotations

import numpy as np

#: Score given to a lost frame for ordering: above every trusted or untrusted fit.
LOST_SCORE = np.inf


def review_keys(score, lost, annotated) -> np.ndarray:
    """Per-frame ordering key (higher = check first); -inf for annotated frames.

    Parameters
    ----------
    score : (N,) array or None
        ``Track.score`` (None for tracks written before scores existed: all 0).
    lost, annotated : (N,) bool arrays
    """
    lost = np.asarray(lost, bool)
    n = len(lost)
    s = np.zeros(n) if score is None else np.nan_to_num(np.asarray(score, dtype=np.float64), nan=LOST_SCORE)
    key = np.where(lost, LOST_SCORE, s)
    return np.where(np.asarray(annotated, bool), -np.inf, key)


def worst_first(tracks: dict, n: int | None = None, skip=()) -> list:
    """Frames of several tracks, worst first.

    Parameters
    ----------
    tracks : dict of clip to Track
    n : int, optional
        At most this many (default: every non-annotated frame).
    skip : set of (clip, index)
        Frames to leave out (e.g. already annotated since the track was made).

    Returns
    -------
    list of (clip, index, score, lost)
        Sorted by lost first, then score descending; ties by clip name and index.
    """
    rows = []
    skip = set(skip)
    for clip in sorted(tracks):
        t = tracks[clip]
        key = review_keys(t.score, t.lost, t.annotated)
        score = np.zeros(len(key)) if t.score is None else np.asarray(t.score, dtype=np.float64)
        for i in np.flatnonzero(np.isfinite(key) | (key == LOST_SCORE)):
            if (clip, int(i)) in skip:
                continue
            rows.append((clip, int(i), float(score[i]), bool(t.lost[i]), float(key[i])))
    rows.sort(key=lambda r: (-r[4], r[0], r[1]))
    out = [r[:4] for r in rows]
    return out if n is None else out[:n]
