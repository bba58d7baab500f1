"""Distance vectors, Eq. 8 and Expression Images on the real GRID reference landmarks."""

import numpy as np
import pytest

from aamcore.correspondence.expression import (
    AGREEMENT_NAMES,
    agreement_features,
    distance_vector,
    expression_image,
    normalise_shape,
    normalised_distances,
    suggest_reference,
)
from aamcore.errors import AamError
from repo_data import reference as load  # the demo's reference landmarks, read-only


def test_distance_vector_matches_hand_computation():
    p = load("s1", "pripzn")[30]
    # By hand: rotate/scale so that 36 -> 45 is the unit x axis.
    a, b = p[36], p[45]
    ang = np.arctan2(b[1] - a[1], b[0] - a[0])
    s = np.hypot(*(b - a))
    R = np.array([[np.cos(-ang), -np.sin(-ang)], [np.sin(-ang), np.cos(-ang)]])
    q = (p - (a + b) / 2) @ R.T / s
    L = lambda i, j: np.hypot(*(q[i] - q[j]))  # noqa: E731
    want = [
        (L(37, 41) + L(38, 40)) / 2,
        (L(43, 47) + L(44, 46)) / 2,
        np.hypot(*(q[19] - q[36:42].mean(0))),
        np.hypot(*(q[24] - q[42:48].mean(0))),
        L(48, 54),
        (L(61, 67) + L(62, 66) + L(63, 65)) / 3,
    ]
    got = distance_vector(p)
    np.testing.assert_allclose(got, want, rtol=1e-12)
    # Distances are pure lengths, so they also equal pixel lengths / inter-ocular distance.
    assert got[4] == pytest.approx(np.hypot(*(p[48] - p[54])) / s, rel=1e-12)
    # Plausible sizes for a frontal face, in inter-ocular units.
    assert 0.03 < got[0] < 0.2 and 0.4 < got[4] < 0.9


def test_normalisation_removes_similarity():
    pts = load("s23", "priazn")[:20]
    th = 0.4
    R = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
    moved = 2.7 * pts @ R.T + np.array([-40.0, 13.0])
    np.testing.assert_allclose(normalise_shape(moved), normalise_shape(pts), atol=1e-12)
    np.testing.assert_allclose(distance_vector(moved), distance_vector(pts), rtol=1e-10)
    q = normalise_shape(pts)
    np.testing.assert_allclose(q[:, 36], np.tile([-0.5, 0.0], (20, 1)), atol=1e-12)
    np.testing.assert_allclose(q[:, 45], np.tile([0.5, 0.0], (20, 1)), atol=1e-12)
    # y still points down: the nose tip lies below the eye line.
    assert (q[:, 30, 1] > 0).all()


def test_agreement_features_are_the_transfer_signals_and_pose_free():
    from aamcore.markup import IBUG68
    from aamcore.transfer.dynamics import signals

    pts = load("s1", "bbaz5s")[:30].copy()
    f = agreement_features(pts)
    assert f.shape == (30, len(AGREEMENT_NAMES)) == (30, 5)
    sig = signals(pts, extra=True)
    for k, name in enumerate(("eye", "lip", "width", "chin")):
        np.testing.assert_allclose(f[:, k], sig[name], rtol=1e-12)
    # The last: the width over the lower-face points' centroid size (pose-free, like the others).
    low = pts[:, IBUG68.lower]
    size = np.sqrt(((low - low.mean(1, keepdims=True)) ** 2).sum((1, 2)))
    np.testing.assert_allclose(f[:, 4], np.hypot(*(pts[:, 48] - pts[:, 54]).T) / size, rtol=1e-10)
    th = -0.3
    R = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
    np.testing.assert_allclose(agreement_features(0.6 * pts @ R.T + 7.0), f, rtol=1e-10)
    pts[3] = np.nan
    assert np.isnan(agreement_features(pts)[3]).all()


def test_missing_frames_stay_nan_and_bad_shapes_raise():
    pts = load("s1", "pripzn")[:3].copy()
    pts[1] = np.nan
    d = distance_vector(pts)
    assert np.isnan(d[1]).all() and np.isfinite(d[[0, 2]]).all()
    assert suggest_reference(pts) in (0, 2)
    with pytest.raises(AamError, match="68, 2"):
        distance_vector(np.zeros((5, 2)))


def test_normalised_distances_and_reference_guard():
    pts = load("s1", "pripzn")
    d = distance_vector(pts)
    r = suggest_reference(pts)
    med = np.median(d[:, :2], axis=0)
    eyes_open = (d[:, 0] >= med[0]) & (d[:, 1] >= med[1])
    assert d[r, 5] == d[eyes_open, 5].max()
    dbar = normalised_distances(d, d[r])
    np.testing.assert_allclose(dbar[r], np.ones(6))
    closed = d[r].copy()
    closed[5] = 0.0
    with pytest.raises(AamError, match="d6"):
        normalised_distances(d, closed)


@pytest.mark.parametrize("speaker, clips", [
    ("s1", ["pripzn", "swwv9a", "lgbs8p", "bbaz5s", "swwj1a", "swiu6p"]),
    ("s23", ["priazn", "lrwp9a"]),
])
def test_suggested_reference_has_open_eyes_and_a_wide_mouth(speaker, clips):
    pts = np.concatenate([load(speaker, c) for c in clips])
    d = distance_vector(pts)
    r = suggest_reference(pts)
    med = np.median(d[:, :2], axis=0)
    assert d[r, 0] >= med[0] and d[r, 1] >= med[1]
    assert (d[:, 5] <= d[r, 5]).mean() >= 0.95          # mouth opening in the top 5%
    if speaker == "s1":
        # The widest mouth overall squints: taking it would inflate every eye d̄.
        widest = int(np.argmax(d[:, 5]))
        assert d[widest, 0] < 0.75 * med[0] and r != widest
        dbar = normalised_distances(d, d[r])
        assert 0.7 < np.median(dbar[:, :2]) < 1.2


def test_suggest_reference_falls_back_to_all_frames():
    pts = load("s1", "pripzn")[:5].copy()
    pts[1:] = np.nan                                     # one valid frame: it is the median
    assert suggest_reference(pts) == 0
    with pytest.raises(AamError, match="no frame"):
        suggest_reference(np.full((3, 68, 2), np.nan))


def test_expression_images_range_difference_and_determinism():
    pts = load("s1", "pripzn")
    d = distance_vector(pts)
    r = suggest_reference(pts)
    dbar = normalised_distances(d, d[r])
    ei = expression_image(dbar)
    assert ei.shape == (75, 48, 48) and ei.dtype == np.float64
    ei = expression_image(dbar, size=64)
    assert ei.min() >= 0.0 and ei.max() <= 1.0
    # Anti-aliased: some pixels partly covered.
    assert ((ei > 0.05) & (ei < 0.95)).any()
    open_i, closed_i = int(np.argmax(d[:, 5])), int(np.argmin(d[:, 5]))
    assert d[open_i, 5] > 3 * d[closed_i, 5]
    diff = np.abs(ei[open_i] - ei[closed_i])
    # The mouth region (lower third) differs over many pixels; it is what changed most.
    assert (diff[40:] > 0.5).sum() > 40
    assert diff[40:].sum() > diff[:40].sum()
    # Identical d̄ -> identical image; batch and single agree.
    np.testing.assert_array_equal(expression_image(dbar[open_i], size=64), ei[open_i])
    # Wider mouth opening -> more bright pixels in the mouth area.
    assert ei[open_i, 40:].sum() > ei[closed_i, 40:].sum()
    # A NaN d̄ gives a NaN image, others are untouched.
    two = expression_image(np.stack([dbar[0], np.full(6, np.nan)]), size=64)
    assert np.isnan(two[1]).all() and np.array_equal(two[0], ei[0])
