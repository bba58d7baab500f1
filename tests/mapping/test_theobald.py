"""Theobald's maps (aamcore.mapping.theobald) on known rotated, scaled and permuted bases."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse

from aamcore.errors import ModelError
from aamcore.mapping.base import make_regressor
from aamcore.mapping.theobald import theobald_shape_map, theobald_texture_map


def _rot(t):
    return np.array([[np.cos(t), -np.sin(t)], [np.sin(t), np.cos(t)]])


def test_theobald_shape_map_rotated_scaled_copy(data):
    ms, Bs = data.src_mean, data.src_components
    n, k = len(ms), len(Bs)
    R, s, t = _rot(0.3), 1.7, np.array([40.0, -12.0])
    signs = np.where(np.arange(k) % 3 == 1, -1.0, 1.0)
    mt = s * ms @ R.T + t
    # Target modes: source modes rotated (still orthonormal), some with flipped sign.
    Bt = (Bs.reshape(k, n, 2) @ R.T).reshape(k, 2 * n) * signs[:, None]
    W = theobald_shape_map(ms, Bs, mt, Bt)
    # A source displacement is scaled by s in the target frame: W = s diag(signs).
    np.testing.assert_allclose(W, s * np.diag(signs), atol=1e-10)
    reg = make_regressor("theobald", W=W).fit()           # needs no pairs
    np.testing.assert_allclose(reg.predict(data.X[:3]), s * data.X[:3] * signs, atol=1e-12)


def test_theobald_texture_map_with_matrix_and_callable(data):
    rng = np.random.default_rng(0)
    Bs = np.linalg.qr(rng.normal(size=(60, 5)))[0].T            # 5 modes, 60 source pixels
    perm = rng.permutation(60)
    P = scipy.sparse.csr_matrix((np.ones(60), (np.arange(60), perm)), shape=(60, 60))
    Bt = Bs[:, perm] * np.array([1, -1, 1, 1, -1])[:, None]       # target = warped source modes
    W1 = theobald_texture_map(Bs, Bt, P)
    W2 = theobald_texture_map(Bs, Bt, lambda v: v[perm])
    np.testing.assert_allclose(W1, np.diag([1, -1, 1, 1, -1]), atol=1e-12)
    np.testing.assert_allclose(W2, W1, atol=1e-12)
    with pytest.raises(ModelError):
        theobald_texture_map(Bs, Bt, scipy.sparse.eye(59))
