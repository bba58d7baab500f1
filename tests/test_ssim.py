"""The vectorised SSIM matrix against scikit-image on real Expression Images."""

import json
from pathlib import Path

import numpy as np
import pytest
from skimage.metrics import structural_similarity

from aamcore.errors import AamError
from aamcore.expression import distance_vector, expression_image, normalised_distances, suggest_reference
from aamcore.ssim import gaussian_window, ssim_matrix, ssim_pair

LANDMARKS = Path(__file__).resolve().parents[2] / "shared" / "data" / "landmarks"


def eis(speaker, clips, step=1):
    pts = []
    for c in clips:
        path = LANDMARKS / f"{speaker}_{c}.landmarks.json"
        if not path.exists():
            pytest.skip(f"reference landmarks {path} are absent (../shared/data not mounted)")
        pts.append(np.asarray(json.loads(path.read_text())["points"], dtype=np.float64)[::step])
    pts = np.concatenate(pts)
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
