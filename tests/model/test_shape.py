"""Shape: similarity transforms, Procrustes, PCA shape models on the real GRID annotations."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import aam_data as D
from aamcore.errors import ModelError
from aamcore.markup import IBUG68
from aamcore.model.shape import (
    align_similarity,
    apply_similarity,
    build_shape_model,
    compose_similarity,
    invert_similarity,
    similarity_basis,
)


def test_similarity_algebra():
    rng = np.random.default_rng(0)
    x = rng.normal(size=(68, 2)) * 30
    a = np.array([1.3, 0.2, 10.0, -5.0])
    b = np.array([0.7, -0.5, 3.0, 8.0])
    y = apply_similarity(x, a)
    np.testing.assert_allclose(align_similarity(x, y), a, atol=1e-10)
    np.testing.assert_allclose(apply_similarity(y, invert_similarity(a)), x, atol=1e-9)
    np.testing.assert_allclose(apply_similarity(x, compose_similarity(b, a)),
                               apply_similarity(y, b), atol=1e-9)


def test_similarity_basis_orthonormal():
    rng = np.random.default_rng(1)
    m = rng.normal(size=(68, 2))
    m -= m.mean(0)
    b = similarity_basis(m)
    np.testing.assert_allclose(b @ b.T, np.eye(4), atol=1e-12)


def test_shape_models_of_s1():
    _, shapes, _ = D.training_set("s1")
    for idx, name in ((np.arange(68), "full"), (IBUG68.upper, "upper"), (IBUG68.lower, "lower")):
        sm = build_shape_model(shapes[:, idx], 0.95)
        k = sm.n_modes
        assert 3 <= k <= 40, (name, k)
        c = sm.components
        np.testing.assert_allclose(c @ c.T, np.eye(k), atol=1e-10)
        # Non-rigid modes are orthogonal to the similarity basis of the mean.
        assert np.abs(c @ similarity_basis(sm.mean).T).max() < 1e-10
        # 95 % of the non-rigid variance: fewer modes would not reach it.
        full = build_shape_model(shapes[:, idx], 1.0)
        frac = np.cumsum(full.eigenvalues) / full.eigenvalues.sum()
        assert frac[k - 1] >= 0.95 - 1e-9 and (k == 1 or frac[k - 2] < 0.95)
        # Projection then instance reproduces the annotated shapes: residual below 1 px RMS
        # (the 5 % of variance left out), and the similarity is recovered.
        res = []
        for s in shapes[:, idx]:
            p, sim = sm.project(s)
            res.append(np.sqrt(((sm.instance(p, sim) - s) ** 2).sum(1).mean()))
        assert np.median(res) < 0.8 and max(res) < 1.5, (name, np.median(res), max(res))


def test_project_recovers_a_placed_instance():
    _, shapes, _ = D.training_set("s1")
    sm = build_shape_model(shapes)
    p = np.sqrt(sm.eigenvalues) * np.linspace(-1.5, 1.5, sm.n_modes)
    sim = np.array([1.7, 0.3, 120.0, 80.0])
    x = sm.instance(p, sim)
    p2, sim2 = sm.project(x)
    np.testing.assert_allclose(p2, p, atol=1e-3)
    np.testing.assert_allclose(sim2, sim, atol=1e-5)


def test_degenerate_shapes_raise():
    rng = np.random.default_rng(2)
    good = rng.normal(size=(6, 68, 2)) * 20 + 100
    for bad in (np.full((68, 2), 5.0),                               # all points equal
                np.stack([np.arange(68.0), 2 * np.arange(68.0)], 1),  # collinear
                np.where(np.arange(68)[:, None] == 3, np.nan, good[0])):  # NaN
        shapes = good.copy()
        shapes[2] = bad
        with pytest.raises(ModelError):
            build_shape_model(shapes)


@settings(max_examples=60, deadline=None)
@given(scale=st.floats(0.05, 20), angle=st.floats(-3.1, 3.1), tx=st.floats(-500, 500),
       ty=st.floats(-500, 500), seed=st.integers(0, 2**31 - 1))
def test_align_similarity_recovers_any_similarity(scale, angle, tx, ty, seed):
    x = np.random.default_rng(seed).normal(size=(20, 2)) * 10
    sim = np.array([scale, angle, tx, ty])
    got = align_similarity(x, apply_similarity(x, sim))
    np.testing.assert_allclose(got[0], scale, rtol=1e-9)
    np.testing.assert_allclose(np.angle(np.exp(1j * (got[1] - angle))), 0, atol=1e-9)
    np.testing.assert_allclose(got[2:], [tx, ty], atol=1e-7 * max(1, scale) * 100)
