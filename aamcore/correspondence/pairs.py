"""Correspondence pairs between source and target frames (METHOD.md §4, paper §4.3-4.4).

From the SSIM matrix ``S`` of source EIs (rows) against target EIs (columns):

- :func:`candidates`: the target frames with ``SD >= delta``, best first,
  the top K per source frame (the paper's Fig. 3 shows 5);
- :func:`default_delta`: a threshold set from the data;
- :func:`auto_pairs`: the automatic mode (the paper's future work): pairs
  spread over the range of the source's expressions;
- :class:`PairSet`: the accepted pairs, at most one per source frame (plain
  data: undo lives in the GUI, as commands on its one undo stack).

Frame ids are ``(clip, index)`` tuples; the functions on matrices work on row
and column numbers, which the caller maps to ids.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from aamcore.errors import AamError

__all__ = ["candidates", "default_delta", "auto_pairs", "z_scores", "NO_AGREEMENT", "WIDTH_AGREEMENT",
           "Pair", "PairSet"]

#: Weights of the z-score agreement terms of :func:`auto_pairs`, one per measure of
#: ``aamcore.correspondence.expression.agreement_features`` (eye opening, lip opening,
#: mouth width, chin to nose, mouth width in the lower-face frame; SSIM units per standard
#: deviation of each subject's measure).
#: Default: none (SSIM alone, the paper's choice); measured options and why none is the
#: default: docs/MAPPING.md ("Pairs that agree on the mouth width").
NO_AGREEMENT = (0.0, 0.0, 0.0, 0.0, 0.0)
#: Mouth width in the lower-face frame 0.1, eye opening 0.05 (see docs/MAPPING.md).
WIDTH_AGREEMENT = (0.05, 0.0, 0.0, 0.0, 0.1)


def _as_matrix(S) -> np.ndarray:
    S = np.asarray(S, dtype=np.float64)
    if S.ndim != 2 or S.shape[0] == 0 or S.shape[1] == 0:
        raise AamError(f"the SSIM matrix must be 2-D (source frames x target frames) and non-empty; got {S.shape}")
    return S


def _ranked(S: np.ndarray, top_k: int):
    """Column order of each row, best first, NaN last; and the sorted scores."""
    key = np.where(np.isnan(S), -np.inf, S)
    k = min(top_k, S.shape[1])
    if k < S.shape[1]:
        # Partition first: O(M) per row instead of a full sort.
        part = np.argpartition(-key, k - 1, axis=1)[:, :k]
    else:
        part = np.broadcast_to(np.arange(S.shape[1]), S.shape).copy()
    vals = np.take_along_axis(key, part, axis=1)
    order = np.argsort(-vals, axis=1, kind="stable")
    idx = np.take_along_axis(part, order, axis=1)
    return idx, np.take_along_axis(S, idx, axis=1)


def candidates(S, delta: float, top_k: int = 5):
    """Candidate target frames per source frame: ``SD >= delta``, best first.

    Parameters
    ----------
    S : array_like, shape (N, M)
        SSIM of each source frame's EI against each target frame's EI.
    delta : float
        Threshold; a target frame is a candidate when ``S >= delta``.
    top_k : int
        How many candidates to return per source frame.

    Returns
    -------
    indices : ndarray of int, shape (N, K)
        Target columns, best first; ``-1`` where a row has fewer than K.
    scores : ndarray of float, shape (N, K)
        Their SSIM; NaN where ``indices`` is -1.
    counts : ndarray of int, shape (N,)
        Number of candidates of each source frame (all with ``S >= delta``,
        not capped at K).
    """
    S = _as_matrix(S)
    if top_k < 1:
        raise AamError(f"top_k must be at least 1; got {top_k}")
    idx, sc = _ranked(S, top_k)
    ok = sc >= delta  # NaN compares False: never a candidate
    idx = np.where(ok, idx, -1)
    sc = np.where(ok, sc, np.nan)
    if idx.shape[1] < top_k:  # fewer target frames than K: pad
        pad = top_k - idx.shape[1]
        idx = np.pad(idx, ((0, 0), (0, pad)), constant_values=-1)
        sc = np.pad(sc, ((0, 0), (0, pad)), constant_values=np.nan)
    counts = (S >= delta).sum(axis=1)
    return idx, sc, counts


def default_delta(S, top_k: int = 5) -> float:
    """Threshold delta set from the data: the median of each row's K-th best SSIM.

    With this rule, half the source frames have at least K candidates and half
    at most K, so the median source frame has K (up to ties): delta adapts to
    how alike the two subjects' EIs are, where a fixed number would give
    no candidates for one pair of subjects and hundreds for another.

    Parameters
    ----------
    S : array_like, shape (N, M)
        SSIM matrix.
    top_k : int
        K.

    Returns
    -------
    float
    """
    S = _as_matrix(S)
    k = min(top_k, S.shape[1])
    _, sc = _ranked(S, k)
    kth = sc[:, k - 1]
    if not np.isfinite(kth).any():
        raise AamError("the SSIM matrix holds no finite value: no EI could be compared")
    return float(np.nanmedian(kth))


def z_scores(features) -> np.ndarray:
    """Each frame's measures as z-scores over its subject's frames.

    Parameters
    ----------
    features : array_like, shape (N, F)
        One subject's per-frame measures (NaN rows for missing frames).

    Returns
    -------
    ndarray, shape (N, F)
        ``(x - mean) / std`` per column over the finite rows; 0 for a column that does not
        vary, NaN for missing frames.
    """
    x = np.asarray(features, dtype=np.float64)
    if x.ndim != 2:
        raise AamError(f"per-frame measures must have shape (N, F); got {x.shape}")
    ok = np.isfinite(x).all(axis=1)
    if not ok.any():
        return np.full(x.shape, np.nan)
    mean, sd = x[ok].mean(axis=0), x[ok].std(axis=0)
    z = (x - mean) / np.where(sd > 0, sd, 1.0)
    z[:, sd <= 0] = 0.0
    z[~ok] = np.nan
    return z


def auto_pairs(S, dbar_source, max_pairs: int = 100, *, min_score: float | None = None,
               source_ids=None, min_gap: int = 1, min_separation: float = 0.05,
               top_k: int = 5, features=None, agreement=NO_AGREEMENT) -> list:
    """Choose correspondence pairs without a person (the automatic mode).

    1. Source frames whose best SSIM is below ``min_score`` (default:
       :func:`default_delta`, i.e. the typical K-th best score) are not
       considered.  Each source frame's best target is its highest SSIM, or,
       given ``features`` (per-frame measures of both subjects, e.g.
       ``expression.agreement_features``), its highest
       ``SSIM - sum_k a_k |z_k - z'_k|``, where ``z_k`` is the frame's measure k
       as a z-score over its own subject's frames (:func:`z_scores`) and
       ``a = agreement`` (e.g. :data:`WIDTH_AGREEMENT`).  Why: the EI draws the
       mouth width (d̄5), but a subject's width varies by a few per cent while
       the opening varies by 100 %, so SSIM ranks targets by the opening and
       leaves the width to chance (demo s1 -> s23: the pairs' widths agree at
       r 0.58; wild d3 -> d18 at -0.51, lip opening 0.99 on both).
       :data:`WIDTH_AGREEMENT` weighs the width in the lower-face model's frame
       (what the lower-face map sees) and, at half that, the eye opening: a
       width term alone buys the width with the eyes (the next best EIs differ
       in the lids).  Z-scores compare each subject's measures within its
       own range; at 0.1 a target one standard deviation off must be 0.1
       better in SSIM to win.  With ``features=None`` or all weights 0 (the
       default, :data:`NO_AGREEMENT`) this is the plain SSIM choice (the
       paper's), kept as the default because the agreeing pairs did not carry
       the width into the exported video without a cost elsewhere
       (docs/MAPPING.md).
    2. Among the rest, farthest-point sampling in d̄ space (each of the six
       distances divided by its spread over the source frames, so that the
       small brow changes count as much as the large mouth changes): start
       from the frame farthest from the mean expression, then repeatedly take
       the frame whose nearest chosen frame is farthest.  This covers the
       range of expressions first and adds near-copies last, not first.
    3. A chosen frame's time neighbours (within ``min_gap`` frames of the
       same clip) are passed over while other frames remain; a frame within
       ``min_separation`` (in the scaled d̄ space) of a chosen one is never
       taken (a near-duplicate).
    4. Each chosen source frame is paired with its best target.

    Parameters
    ----------
    S : array_like, shape (N, M)
        SSIM matrix (source x target).
    dbar_source : array_like, shape (N, 6)
        The source frames' normalised distance vectors.
    max_pairs : int
        Most pairs to return (the paper used 100).
    min_score : float, optional
        Smallest acceptable best SSIM of a source frame.
    source_ids : sequence of (clip, index), optional
        Frame ids of the rows, to know which frames are neighbours in time;
        default: the rows are consecutive frames of one clip.
    min_gap : int
        Frames of the same clip closer than or equal to this are neighbours.
    min_separation : float
        Scaled d̄ distance under which two frames are near-duplicates.
    top_k : int
        K used by the default ``min_score``.
    features : (array_like (N, F), array_like (M, F)), optional
        Per-frame measures of the source rows and the target columns, for the agreement
        terms (F = 5 for ``expression.agreement_features`` and the weights here).
    agreement : sequence of F floats
        Weights of the measures' z-score gaps (default :data:`NO_AGREEMENT`: SSIM alone).

    Returns
    -------
    list of (int, int)
        ``(source row, target column)`` pairs, in the order chosen (most
        distinct expressions first); at most one per source row.
    """
    S = _as_matrix(S)
    n = S.shape[0]
    x = np.asarray(dbar_source, dtype=np.float64)
    if x.shape != (n, 6):
        raise AamError(f"dbar_source must have one 6-vector per source frame, shape ({n}, 6); got {x.shape}")
    if max_pairs < 1:
        return []
    if source_ids is None:
        clip_of = np.zeros(n, dtype=int)
        frame_of = np.arange(n)
    else:
        if len(source_ids) != n:
            raise AamError(f"source_ids must name the {n} source frames; got {len(source_ids)}")
        clips = [str(c) for c, _ in source_ids]
        _, clip_of = np.unique(clips, return_inverse=True)
        frame_of = np.array([int(i) for _, i in source_ids])

    key = np.where(np.isnan(S), -np.inf, S)
    best_j = np.argmax(key, axis=1)
    best_s = key[np.arange(n), best_j]
    weights = np.asarray(agreement, dtype=np.float64)
    if weights.ndim != 1 or not (np.isfinite(weights).all() and (weights >= 0).all()):
        raise AamError(f"agreement must be finite weights >= 0, one per measure; got {agreement!r}")
    if features is not None:
        try:
            fs, ft = (np.asarray(f, dtype=np.float64) for f in features)
        except (TypeError, ValueError):
            raise AamError("features must be (source measures (N, F), target measures (M, F))") from None
        want = ((n, len(weights)), (S.shape[1], len(weights)))
        if (fs.shape, ft.shape) != want:
            raise AamError(f"features must have shapes {want[0]} (source) and {want[1]} (target), one "
                           f"measure per agreement weight; got {fs.shape} and {ft.shape}")
        if weights.any():
            zs, zt = z_scores(fs), z_scores(ft)
            score = key.copy()
            for k in np.flatnonzero(weights):  # one (N, M) term per weighted measure
                # A missing frame (NaN) adds nothing: it is then judged by SSIM alone.
                score -= weights[k] * np.nan_to_num(np.abs(zs[:, k, None] - zt[None, :, k]), nan=0.0)
            best_j = np.argmax(score, axis=1)
    if min_score is None:
        min_score = default_delta(S, top_k)
    eligible = np.isfinite(best_s) & (best_s >= min_score) & np.isfinite(x).all(axis=1)
    if not eligible.any():
        return []

    spread = np.nanstd(x[eligible], axis=0)
    z = (x - np.nanmean(x[eligible], axis=0)) / np.where(spread > 0, spread, 1.0)
    z[~eligible] = 0.0
    # Distance of every frame to its nearest chosen frame; starts as the
    # distance to the mean so the first pick is the most extreme expression.
    nearest = np.where(eligible, np.linalg.norm(z, axis=1), -np.inf)
    taken = np.zeros(n, dtype=bool)
    near_time = np.zeros(n, dtype=bool)
    chosen: list[int] = []
    # One iteration per chosen pair (<= max_pairs), each vectorised over frames.
    while len(chosen) < max_pairs:
        free = eligible & ~taken & (nearest >= min_separation if chosen else eligible)
        if not free.any():
            break
        pool = free & ~near_time
        if not pool.any():
            pool = free  # only time neighbours left: accept them rather than stop short
        i = int(np.argmax(np.where(pool, nearest, -np.inf)))
        chosen.append(i)
        taken[i] = True
        near_time |= (clip_of == clip_of[i]) & (np.abs(frame_of - frame_of[i]) <= min_gap)
        nearest = np.minimum(nearest, np.linalg.norm(z - z[i], axis=1))
        nearest[~eligible] = -np.inf
    return [(i, int(best_j[i])) for i in chosen]


# --- accepted pairs -------------------------------------------------------------

def _frame_id(fid, what: str) -> tuple:
    try:
        clip, index = fid
    except (TypeError, ValueError):
        raise AamError(f"{what} frame id must be (clip, index); got {fid!r}") from None
    if not isinstance(clip, str) or not clip:
        raise AamError(f"{what} frame id must start with a clip name; got {fid!r}")
    if isinstance(index, bool) or not isinstance(index, (int, np.integer)) or index < 0:
        raise AamError(f"{what} frame index must be a non-negative integer; got {fid!r}")
    return (clip, int(index))


@dataclass(frozen=True)
class Pair:
    """One accepted correspondence pair.

    Attributes
    ----------
    source, target : (str, int)
        Frame ids ``(clip, index)``.
    ssim : float or None
        The pair's SSIM of EIs, if known.
    how : str
        ``"manual"`` (a person chose it) or ``"auto"`` (:func:`auto_pairs`).
    """

    source: tuple
    target: tuple
    ssim: float | None = None
    how: str = "manual"


class PairSet:
    """The accepted pairs: at most one per source frame.

    Plain data with checked changes; it keeps no history.  An editor that
    offers undo records the pairs a change replaced (:meth:`get` before the
    change) and puts them back with :meth:`restore`.
    """

    HOWS = ("manual", "auto")

    def __init__(self, pairs=()):
        self._pairs: dict[tuple, Pair] = {}
        for p in pairs:
            p = self._make(p.source, p.target, p.ssim, p.how) if isinstance(p, Pair) else self._make(*p)
            self._pairs[p.source] = p

    # -- queries
    def __len__(self) -> int:
        return len(self._pairs)

    def __iter__(self):
        """Pairs in order of source frame id."""
        return iter([self._pairs[k] for k in sorted(self._pairs)])

    def __contains__(self, source) -> bool:
        return _frame_id(source, "source") in self._pairs

    def __eq__(self, other) -> bool:
        return isinstance(other, PairSet) and self._pairs == other._pairs

    def get(self, source):
        """The pair of a source frame, or None."""
        return self._pairs.get(_frame_id(source, "source"))

    def copy(self) -> PairSet:
        return PairSet(self)

    # -- changes
    @staticmethod
    def _make(source, target, ssim=None, how="manual") -> Pair:
        if how not in PairSet.HOWS:
            raise AamError(f"a pair's 'how' must be one of {PairSet.HOWS}; got {how!r}")
        if ssim is not None:
            try:
                ssim = float(ssim)
            except (TypeError, ValueError):
                raise AamError(f"a pair's ssim must be a number or None; got {ssim!r}") from None
            if not math.isfinite(ssim):
                raise AamError(f"a pair's ssim must be a finite number or None; got {ssim}")
        return Pair(_frame_id(source, "source"), _frame_id(target, "target"), ssim, how)

    def accept(self, source, target, ssim=None, how: str = "manual") -> Pair:
        """Accept a pair; it replaces an earlier pair of the same source frame.

        Returns
        -------
        Pair
            The new pair.
        """
        p = self._make(source, target, ssim, how)
        self._pairs[p.source] = p
        return p

    def accept_many(self, pairs, how: str = "auto") -> int:
        """Accept several ``(source, target, ssim)`` pairs (all checked before any is taken).

        A later pair of the same source frame wins.  Returns the number of
        source frames whose pair changed.
        """
        staged: dict = {}
        for item in pairs:
            src, tgt, *rest = item
            p = self._make(src, tgt, rest[0] if rest else None, how)
            staged[p.source] = p
        changed = [s for s, p in staged.items() if self._pairs.get(s) != p]
        self._pairs.update(staged)
        return len(changed)

    def reject(self, source) -> Pair:
        """Remove the pair of a source frame; returns the removed pair.

        Raises
        ------
        AamError
            If that source frame has no accepted pair.
        """
        src = _frame_id(source, "source")
        if src not in self._pairs:
            raise AamError(f"source frame {src[0]}:{src[1]} has no accepted pair to reject")
        return self._pairs.pop(src)

    def clear(self) -> None:
        """Remove every pair."""
        self._pairs.clear()

    def restore(self, source, pair: Pair | None) -> None:
        """Make ``pair`` the pair of ``source`` again, or leave it unpaired when None (an undo)."""
        src = _frame_id(source, "source")
        if pair is None:
            self._pairs.pop(src, None)
        else:
            p = self._make(pair.source, pair.target, pair.ssim, pair.how)
            if p.source != src:
                raise AamError(f"pair of {p.source[0]}:{p.source[1]} restored as the pair of {src[0]}:{src[1]}")
            self._pairs[src] = p

    # -- files
    def to_json(self) -> dict:
        """A plain JSON-able dict of the pairs (not the history)."""
        return {
            "version": 1,
            "pairs": [
                {"source": list(p.source), "target": list(p.target), "ssim": p.ssim, "how": p.how}
                for p in self
            ],
        }

    @classmethod
    def from_json(cls, obj) -> PairSet:
        """Rebuild a PairSet from :meth:`to_json` output.

        Raises
        ------
        AamError
            If the object is not a pair set, or a pair is malformed, or two
            pairs share a source frame.
        """
        if not isinstance(obj, dict) or not isinstance(obj.get("pairs"), list):
            raise AamError("a pair set must be an object with a 'pairs' list")
        if obj.get("version", 1) != 1:
            raise AamError(f"unsupported pair set version {obj.get('version')!r} (expected 1)")
        pairs = []
        seen = set()
        for k, item in enumerate(obj["pairs"]):
            if not isinstance(item, dict) or "source" not in item or "target" not in item:
                raise AamError(f"pair {k}: expected an object with 'source' and 'target'")
            try:
                p = PairSet._make(tuple(item["source"]), tuple(item["target"]),
                                  item.get("ssim"), item.get("how", "manual"))
            except AamError as e:
                raise AamError(f"pair {k}: {e}") from None
            except TypeError:
                raise AamError(f"pair {k}: source and target must be [clip, index]") from None
            if p.source in seen:
                raise AamError(f"pair {k}: source frame {p.source[0]}:{p.source[1]} is paired twice")
            seen.add(p.source)
            pairs.append(p)
        return cls(pairs)
