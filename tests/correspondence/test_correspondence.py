"""Candidates, default delta, automatic pairs and the PairSet, on the real demo clips."""

import json

import numpy as np
import pytest

from aamcore.correspondence.expression import (
    agreement_features,
    distance_vector,
    expression_image,
    normalised_distances,
    suggest_reference,
)
from aamcore.correspondence.pairs import WIDTH_AGREEMENT, PairSet, auto_pairs, candidates, default_delta, z_scores
from aamcore.correspondence.ssim import ssim_matrix
from aamcore.errors import AamError
from repo_data import reference

SOURCE = ("s1", ["pripzn", "swwv9a", "lgbs8p", "bbaz5s", "swwj1a", "swiu6p"])
TARGET = ("s23", ["priazn", "lrwp9a"])


def subject(speaker, clips, step):
    pts, ids = [], []
    for c in clips:
        p = reference(speaker, c)
        keep = np.arange(0, len(p), step)
        pts.append(p[keep])
        ids += [(c, int(i)) for i in keep]
    pts = np.concatenate(pts)
    d = distance_vector(pts)
    dbar = normalised_distances(d, d[suggest_reference(pts)])
    return ids, d, dbar, expression_image(dbar), agreement_features(pts)


@pytest.fixture(scope="module")
def demo():
    # Every 3rd source frame (150) against every 2nd target frame (75): the demo's
    # structure at a sixth of the cost.
    sid, sd, sdbar, sei, sf = subject(*SOURCE, step=3)
    tid, td, tdbar, tei, tf = subject(*TARGET, step=2)
    S = ssim_matrix(sei, tei, data_range=1.0)
    return dict(sid=sid, sd=sd, sdbar=sdbar, sf=sf, tid=tid, td=td, tf=tf, S=S)


def test_candidates_sorted_thresholded_and_counted(demo):
    S = demo["S"]
    delta = float(np.quantile(S, 0.95))
    idx, sc, counts = candidates(S, delta, top_k=5)
    assert idx.shape == sc.shape == (S.shape[0], 5)
    np.testing.assert_array_equal(counts, (S >= delta).sum(1))
    valid = idx >= 0
    np.testing.assert_array_equal(valid.sum(1), np.minimum(counts, 5))
    assert np.isnan(sc[~valid]).all() and (sc[valid] >= delta).all()
    # Scores are the matrix entries, sorted best first, and nothing better was skipped.
    rows = np.nonzero(valid)[0]
    np.testing.assert_array_equal(sc[valid], S[rows, idx[valid]])
    assert (np.diff(np.where(valid, sc, -2.0), axis=1) <= 0).all()
    full = np.sort(S, axis=1)[:, ::-1][:, :5]
    np.testing.assert_array_equal(sc[valid], full[valid])
    # Both kinds of rows occur at this delta: with fewer than K and with K.
    assert (counts < 5).any() and (counts >= 5).any()


def test_candidates_nan_rows_and_small_matrices():
    S = np.array([[0.9, np.nan, 0.7], [np.nan, np.nan, np.nan]])
    idx, sc, counts = candidates(S, 0.5, top_k=5)
    np.testing.assert_array_equal(idx, [[0, 2, -1, -1, -1], [-1] * 5])
    np.testing.assert_array_equal(counts, [2, 0])
    assert sc[0, 0] == 0.9 and np.isnan(sc[1]).all()
    with pytest.raises(AamError):
        candidates(np.zeros(3), 0.5)


def test_default_delta_gives_median_count_of_k(demo):
    S = demo["S"]
    for k in (3, 5, 10):
        delta = default_delta(S, top_k=k)
        _, _, counts = candidates(S, delta, top_k=k)
        assert np.median(counts) == pytest.approx(k, abs=1)
        assert 0.0 < delta < 1.0


def test_auto_pairs_cover_expressions_one_per_source(demo):
    S, sdbar, sid, sd = demo["S"], demo["sdbar"], demo["sid"], demo["sd"]
    pairs = auto_pairs(S, sdbar, max_pairs=30, source_ids=sid)
    assert 20 <= len(pairs) <= 30
    src = [i for i, _ in pairs]
    assert len(set(src)) == len(src)  # at most one target per source frame
    # Each pair uses that source frame's best target (SSIM alone without the target's d̄).
    for i, j in pairs:
        assert S[i, j] == S[i].max()
    # Coverage: the chosen frames' inner-mouth openings span most of the source's range.
    d6 = sd[:, 5]
    chosen = d6[src]
    assert (chosen.max() - chosen.min()) > 0.8 * (d6.max() - d6.min())
    # ...and are more spread than the best-scoring 30 frames would be.
    top = np.argsort(-S.max(1))[:30]
    assert chosen.std() > d6[top].std()
    # No near-duplicates, and no two chosen frames adjacent in time (frames are every 3rd,
    # so neighbours in the list are 3 frames apart: min_gap=3 forbids them).
    pairs3 = auto_pairs(S, sdbar, max_pairs=30, source_ids=sid, min_gap=3)
    ids = [sid[i] for i, _ in pairs3]
    for a in range(len(ids)):
        for b in range(a + 1, len(ids)):
            assert not (ids[a][0] == ids[b][0] and abs(ids[a][1] - ids[b][1]) <= 3)
    z = sdbar[[i for i, _ in pairs3]] / sdbar.std(0)
    dist = np.linalg.norm(z[:, None] - z[None], axis=-1)[np.triu_indices(len(z), 1)]
    assert dist.min() > 0.05


def test_auto_pairs_agree_on_mouth_width(demo):
    # SSIM alone pairs by the opening and leaves the width to chance; the agreement terms
    # (WIDTH_AGREEMENT: the lower-face frame's width and the eyes) make the pairs' widths
    # covary (s1 -> s23, reference landmarks) and keep the opening and the eyes.
    S, sdbar, sid, sf, tf = (demo[k] for k in ("S", "sdbar", "sid", "sf", "tf"))
    plain = auto_pairs(S, sdbar, max_pairs=60, source_ids=sid)
    plain_too = auto_pairs(S, sdbar, max_pairs=60, source_ids=sid, features=(sf, tf))  # default: SSIM alone
    agreed = auto_pairs(S, sdbar, max_pairs=60, source_ids=sid, features=(sf, tf), agreement=WIDTH_AGREEMENT)
    assert plain == plain_too

    def r(pairs, k):  # k: eye, lip, width, chin, width in the lower-face frame
        i, j = np.array(pairs).T
        return np.corrcoef(sf[i, k], tf[j, k])[0, 1]

    # The same source frames (the choice of targets does not move the sampling).
    assert [i for i, _ in agreed] == [i for i, _ in plain]
    assert r(plain, 4) < 0.6 and r(agreed, 4) > 0.8
    assert r(plain, 2) < 0.6 and r(agreed, 2) > r(plain, 2) + 0.1
    assert r(agreed, 3) > r(plain, 3)  # the jaw follows the lower-face width
    # (A sixth of the demo's frames: fewer targets to choose from than a run has.)
    assert r(agreed, 1) > 0.96 and r(agreed, 0) > r(plain, 0)
    # Each target is the best of SSIM minus the weighted z-score gaps: it gives up SSIM
    # only for agreement, at most what its best-SSIM rival's gaps cost.
    zs, zt = z_scores(sf), z_scores(tf)
    w = np.asarray(WIDTH_AGREEMENT)
    for i, j in agreed:
        score = S[i] - (w * np.abs(zs[i] - zt)).sum(1)
        assert score[j] == pytest.approx(score.max(), abs=1e-12)
        k = int(np.argmax(S[i]))
        assert S[i, k] - S[i, j] <= (w * np.abs(zs[i] - zt[k])).sum() + 1e-12
    assert np.allclose(zs.mean(0), 0) and np.allclose(zs.std(0), 1)
    with pytest.raises(AamError, match="features"):
        auto_pairs(S, sdbar, features=(sf, tf[:-1]))
    with pytest.raises(AamError, match="agreement"):
        auto_pairs(S, sdbar, features=(sf, tf), agreement=(0, 0, -1, 0, 0))


def test_auto_pairs_respect_score_floor():
    S = np.array([[0.9, 0.1], [0.2, 0.3], [0.1, 0.95]])
    dbar = np.array([[1, 1, 1, 1, 1, 0.1], [1, 1, 1, 1, 1, 0.5], [1, 1, 1, 1, 1, 1.0]])
    # Row 1's best score (0.3) is under the floor: it is never paired.
    assert sorted(auto_pairs(S, dbar, min_score=0.5)) == [(0, 0), (2, 1)]
    assert auto_pairs(S, dbar, min_score=0.99) == []
    with pytest.raises(AamError, match="6"):
        auto_pairs(S, dbar[:, :5])


def test_pairset_accept_replace_reject_restore():
    ps = PairSet()
    ps.accept(("pripzn", 3), ("priazn", 10), ssim=0.91)
    ps.accept(("pripzn", 7), ("priazn", 12))
    assert len(ps) == 2 and ps.get(("pripzn", 3)).target == ("priazn", 10)
    before = ps.get(("pripzn", 3))
    ps.accept(("pripzn", 3), ("lrwp9a", 4), ssim=0.88)  # replaces: one per source
    assert len(ps) == 2 and ps.get(("pripzn", 3)).target == ("lrwp9a", 4)
    removed = ps.reject(("pripzn", 7))
    assert ("pripzn", 7) not in ps and len(ps) == 1 and removed.target == ("priazn", 12)
    # Plain data: no history; an editor puts back what it recorded.
    assert not hasattr(ps, "undo") and not hasattr(ps, "redo") and not hasattr(ps, "can_undo")
    ps.restore(("pripzn", 3), before)
    ps.restore(("pripzn", 7), removed)
    assert ps.get(("pripzn", 3)) == before and ps.get(("pripzn", 7)) == removed
    ps.restore(("pripzn", 7), None)
    assert ("pripzn", 7) not in ps
    with pytest.raises(AamError, match="restored as"):
        ps.restore(("pripzn", 8), before)
    n = ps.accept_many([(("bbaz5s", i), ("priazn", i), 0.9) for i in range(5)])
    assert n == 5 and len(ps) == 6
    assert ps.accept_many([(("bbaz5s", 0), ("priazn", 0), 0.9)]) == 0  # unchanged
    copy = ps.copy()
    ps.clear()
    assert len(ps) == 0 and len(copy) == 6 and copy != ps
    with pytest.raises(AamError, match="no accepted pair"):
        ps.reject(("bbaz5s", 0))
    with pytest.raises(AamError):
        ps.accept(("pripzn", -1), ("priazn", 0))
    with pytest.raises(AamError):
        ps.accept(("pripzn", 1), ("priazn", 0), how="guess")
    with pytest.raises(AamError):  # a bad pair in a batch: nothing is taken
        ps.accept_many([(("bbaz5s", 1), ("priazn", 1)), (("bbaz5s", -2), ("priazn", 0))])
    assert len(ps) == 0


def test_pairset_json_round_trip():
    ps = PairSet()
    ps.accept(("pripzn", 3), ("priazn", 10), ssim=0.91)
    ps.accept(("lgbs8p", 70), ("lrwp9a", 2), how="auto")
    obj = json.loads(json.dumps(ps.to_json()))
    back = PairSet.from_json(obj)
    assert list(back) == list(ps) and len(back) == 2
    assert back.get(("lgbs8p", 70)).how == "auto" and back.get(("pripzn", 3)).ssim == 0.91
    bad = {"pairs": obj["pairs"] + [obj["pairs"][0]]}
    with pytest.raises(AamError, match="paired twice"):
        PairSet.from_json(bad)
    with pytest.raises(AamError, match="pair 0"):
        PairSet.from_json({"pairs": [{"source": ["a"], "target": ["b", 1]}]})
    with pytest.raises(AamError):
        PairSet.from_json([1, 2])
