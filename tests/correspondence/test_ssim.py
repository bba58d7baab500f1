"""The vectorised SSIM matrix against scikit-image on real Expression Images."""

import numpy as np
import pytest
from skimage.metrics import structural_similarity

from aamcore.correspondence.expression import distance_vector, expression_image, normalised_distances, suggest_reference
from aamcore.correspondence.ssim import gaussian_window, ssim_matrix, ssim_pair
from aamcore.errors import AamError
from repo_data import reference


def eis(speaker, clips, step=1):
    pts = np.concatenate([reference(speaker, c)[::step] for c in clips])
    d = distance_vector(pts)
    return expression_image(normalised_distances(d, d[suggest_reference(pts)]))


def sk(x, y, sigma=1.5, data_range=1.0):
    return structural_similarity(x, y, gaussian_weights=True, sigma=sigma,
                                 use_sample_covariance=False, data_range=data_range)


def test_matrix_equals_skimage_on_real_eis():
    a = eis("s1", ["pripzn", "swwv9a"], step=5)   # 30 source EIs
    b = eis("s23", ["priazn", "lrwp9a"], step=6)  # 26 target EIs
    S = ssim_matrix(a, b, data_range=1.0)
    assert S.shape == (len(a), len(b))
    ref = np.array([[sk(x, y) for y in b] for x in a])
    assert np.abs(S - ref).max() < 1e-6
    # Not a trivial matrix: scores spread, and the best matches are good.
    assert S.max() > 0.9 and S.min() < 0.8
    # Chunking does not change the result.
    np.testing.assert_allclose(ssim_matrix(a, b, data_range=1.0, chunk=7), S, atol=1e-14)
    assert ssim_pair(a[3], b[4], 1.0) == pytest.approx(ref[3, 4], abs=1e-12)
    assert ssim_pair(a[0], a[0], 1.0) == pytest.approx(1.0, abs=1e-12)


def test_default_size_eis_threads_chunks_and_progress():
    a = eis("s1", ["lgbs8p"], step=3)   # 25 source EIs at the default size
    b = eis("s23", ["lrwp9a"], step=4)  # 19 target EIs
    calls = []
    S1 = ssim_matrix(a, b, data_range=1.0, threads=1)
    S2 = ssim_matrix(a, b, data_range=1.0, threads=2, progress=lambda d, t: calls.append((d, t)))
    np.testing.assert_array_equal(S1, S2)          # the thread count does not change a bit
    np.testing.assert_allclose(ssim_matrix(a, b, data_range=1.0, chunk=4), S1, atol=1e-14)
    assert calls[-1] == (len(a), len(a)) and [d for d, _ in calls] == sorted(d for d, _ in calls)
    ref = np.array([[sk(x, y) for y in b] for x in a])
    assert np.abs(S1 - ref).max() < 1e-6


def test_disjoint_and_partly_overlapping_supports():
    # Exercises every closed-form branch: pixels zero in all images, pixels
    # active in the sources only / targets only, and overlapping ones.
    rng = np.random.default_rng(1)
    a = np.zeros((5, 40, 44))
    b = np.zeros((4, 40, 44))
    a[:, 3:15, 2:20] = rng.random((5, 12, 18))
    a[:, 20:30, 25:30] = rng.random((5, 10, 5)) > 0.5
    b[:, 22:35, 24:40] = rng.random((4, 13, 16))
    b[2] = 0.0                                      # an all-black image
    S = ssim_matrix(a, b, data_range=1.0)
    ref = np.array([[sk(x, y) for y in b] for x in a])
    assert np.abs(S - ref).max() < 1e-12
    S0 = ssim_matrix(np.zeros((2, 30, 30)), np.zeros((3, 30, 30)), data_range=1.0)
    np.testing.assert_array_equal(S0, np.ones((2, 3)))
    c = a.copy()
    c[1, 5, 5] = np.nan
    Sn = ssim_matrix(c, b, data_range=1.0)
    assert np.isnan(Sn[1]).all()
    np.testing.assert_allclose(Sn[[0, 2, 3, 4]], ssim_matrix(a[[0, 2, 3, 4]], b, data_range=1.0), atol=1e-14)


def test_other_sigma_range_and_odd_sizes():
    rng = np.random.default_rng(0)
    a = rng.random((4, 33, 47)) * 255
    b = rng.random((3, 33, 47)) * 255
    S = ssim_matrix(a, b, data_range=255.0, sigma=1.0)
    ref = np.array([[sk(x, y, sigma=1.0, data_range=255.0) for y in b] for x in a])
    assert np.abs(S - ref).max() < 1e-10
    w = gaussian_window(1.5)
    assert len(w) == 11 and w.sum() == pytest.approx(1.0)


def test_bad_input():
    with pytest.raises(AamError, match="same"):
        ssim_matrix(np.zeros((2, 20, 20)), np.zeros((2, 20, 21)), data_range=1.0)
    with pytest.raises(AamError, match="data_range"):
        ssim_matrix(np.zeros((2, 20, 20)), np.zeros((2, 20, 20)), data_range=0)
    with pytest.raises(AamError, match="window"):
        ssim_matrix(np.zeros((1, 8, 8)), np.zeros((1, 8, 8)), data_range=1.0)
