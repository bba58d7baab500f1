"""Temporal-dynamics signals and correlations (METHOD §7)."""

import numpy as np
import pytest

import transfer_data as td
from aamcore.errors import AamError
from aamcore.model.shape import apply_similarity
from aamcore.transfer.dynamics import (
    EXTRA_SIGNALS,
    SIGNALS,
    blink_closure,
    correlations,
    pearson,
    signal_ranges,
    signals,
)


@pytest.fixture(scope="module")
def track():
    pts = td.project().reference_landmarks(td.SOURCE, td.UNSEEN).copy()
    pts.setflags(write=False)  # module-scoped: shared by the tests below, so read-only
    return pts


def test_signals_are_the_documented_distances_in_eye_corner_units(track):
    p = track[:5]
    s = signals(p)
    iod = np.linalg.norm(p[:, 36] - p[:, 45], axis=1)

    def d(i, j):
        return np.linalg.norm(p[:, i] - p[:, j], axis=1) / iod

    np.testing.assert_allclose(s["eye"], (d(37, 41) + d(38, 40) + d(43, 47) + d(44, 46)) / 4)
    np.testing.assert_allclose(s["lip"], (d(61, 67) + d(62, 66) + d(63, 65)) / 3)
    np.testing.assert_allclose(s["chin"], d(8, 30))
    assert set(s) == set(SIGNALS)
    x = signals(p, extra=True)
    assert set(x) == set(SIGNALS) | set(EXTRA_SIGNALS)
    np.testing.assert_allclose(x["width"], d(48, 54))
    right, left = p[:, 36:42].mean(1), p[:, 42:48].mean(1)
    brow = (np.linalg.norm(p[:, 19] - right, axis=1) + np.linalg.norm(p[:, 24] - left, axis=1)) / (2 * iod)
    np.testing.assert_allclose(x["brow"], brow)


def test_blink_closure_is_one_minus_min_over_median_of_the_finite_frames():
    assert blink_closure([0.2, 0.3, np.nan, 0.1, 0.3, 0.25]) == pytest.approx(1 - 0.1 / 0.25)


def test_signals_ignore_head_pose(track):
    moved = apply_similarity(track, (1.7, 0.4, 30.0, -12.0))
    a, b = signals(track), signals(moved)
    for k in a:
        np.testing.assert_allclose(a[k], b[k], rtol=1e-10)


def test_correlations_of_a_track_with_itself_and_with_a_posed_copy(track):
    moved = apply_similarity(track, (0.8, -0.2, 5.0, 9.0))
    r = correlations(track, moved)
    assert set(r) == {"lip_r", "eye_r", "chin_r"}
    assert all(v == pytest.approx(1.0) for v in r.values())


def test_real_speech_has_dynamics(track):
    s = signals(track)
    assert np.ptp(s["lip"]) > 0.08  # mouth opens and closes over a GRID sentence
    assert np.ptp(s["eye"]) > 0.03  # at least one blink
    assert 0.8 < s["chin"].mean() < 1.4


def test_missing_frames_are_skipped():
    rng = np.random.default_rng(1)
    x = rng.normal(size=50)
    y = 2 * x + rng.normal(scale=0.1, size=50)
    x[[3, 7]] = np.nan
    y[10] = np.nan
    ok = np.isfinite(x) & np.isfinite(y)
    assert pearson(x, y) == pytest.approx(np.corrcoef(x[ok], y[ok])[0, 1])


def test_constant_or_too_short_series_give_nan():
    assert np.isnan(pearson(np.arange(10.0), np.full(10, 3.0)))
    assert np.isnan(pearson([1.0, 2.0], [1.0, 3.0]))
    assert pearson(np.arange(10.0), -np.arange(10.0)) == pytest.approx(-1.0)


def test_bad_shapes_raise(track):
    with pytest.raises(AamError, match=r"\(N, 68, 2\)"):
        signals(np.zeros((4, 10, 2)))
    with pytest.raises(AamError, match="frames"):
        correlations(track[:5], track[:6])
    single = signals(track[0])  # one frame is accepted as (68, 2)
    assert single["lip"].shape == (1,)


def test_signal_ranges_are_percentiles_of_the_finite_frames(track):
    r = signal_ranges(track)
    s = signals(track, extra=True)
    assert set(r) == set(SIGNALS) | set(EXTRA_SIGNALS)
    for k, (lo, hi) in r.items():
        assert (lo, hi) == pytest.approx(tuple(np.percentile(s[k], (5, 95))))
        assert lo < hi
    lost = track.copy()
    lost[::3] = np.nan  # lost frames are left out, not counted as zero
    lo, hi = signal_ranges(lost)["lip"]
    assert (lo, hi) == pytest.approx(tuple(np.percentile(s["lip"][np.isfinite(lost[:, 0, 0])], (5, 95))))
    assert signal_ranges(track, (0, 100))["lip"] == pytest.approx((s["lip"].min(), s["lip"].max()))
    assert all(np.isnan(v).all() for v in signal_ranges(np.full((3, 68, 2), np.nan)).values())
