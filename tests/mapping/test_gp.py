"""The GP mappings (aamcore.mapping.gp): exact likelihoods and gradients, the coupling
of outputs, the block fallback; on real paired parameters (tests/mapping_data.py), the
demo's pairs (tests/transfer_data.py) and synthetic data."""

from __future__ import annotations

import numpy as np
import pytest

import transfer_data as td
from aamcore.mapping.base import Regressor, make_regressor
from aamcore.mapping.evaluation import rmse
from aamcore.mapping.gp import CoregionalGP, _ConvKernel, _gp_nll, _sqdist


def test_gp_gradient_matches_finite_differences(data):
    Xn = data.X[:15] / np.linalg.norm(data.X[:15], axis=1).mean()
    Yn = (data.Y[:15, :3] - data.Y[:15, :3].mean(0)) / data.Y[:15, :3].std(0)
    kern = _ConvKernel(3, 2, Xn.shape[1])
    theta = np.random.default_rng(3).normal(-0.5, 0.4, kern.n_params())
    R, y = _sqdist(Xn, Xn), Yn.T.ravel()
    _, g = _gp_nll(theta, kern, R, y, 15)
    h = 1e-6
    num = [(_gp_nll(theta + e, kern, R, y, 15)[0] - _gp_nll(theta - e, kern, R, y, 15)[0]) / (2 * h)
           for e in np.eye(len(theta)) * h]
    np.testing.assert_allclose(g, num, rtol=1e-4, atol=1e-5)


def test_gp_marginal_likelihood_increases(data, gp_split):
    tr, _, gp, _ = gp_split
    start = gp._start_theta(gp._Yn, np.random.default_rng(0), jitter=False)
    before, after = gp.log_marginal_likelihood(start), gp.log_marginal_likelihood()
    assert after > before + 10, (before, after)


def test_gp_beats_independent_gps_on_held_out_pairs(data, gp_split):
    tr, te, gp, ind = gp_split
    e_gp = rmse(gp.predict(data.X[te]), data.Y[te])
    e_ind = rmse(ind.predict(data.X[te]), data.Y[te])
    e_mean = rmse(make_regressor("mean").fit(data.X[tr], data.Y[tr]).predict(data.X[te]), data.Y[te])
    assert e_gp <= e_ind < e_mean, (e_gp, e_ind, e_mean)
    m = gp.matrices()
    assert m["W"].shape == (8, 22) and m["output_covariance"].shape == (8, 8)
    np.testing.assert_allclose(np.diag(m["output_correlation"]), 1.0)
    # The shared latent process couples the outputs: some cross-covariances are far from zero.
    off = np.abs(m["output_correlation"][~np.eye(8, dtype=bool)])
    assert off.max() > 0.1


def test_gp_sensitivity_is_the_mean_jacobian(data, gp_split):
    tr, _, gp, _ = gp_split
    Xtr, h = data.X[tr], 1e-6
    num = np.zeros((8, 22))
    for k in range(22):
        e = np.zeros(22)
        e[k] = h
        num[:, k] = ((gp.predict(Xtr + e) - gp.predict(Xtr - e)) / (2 * h)).mean(0)
    np.testing.assert_allclose(gp.matrices()["W"], num, rtol=1e-4, atol=1e-6 * np.abs(num).max())


def test_gp_block_fallback_for_many_outputs(data, tmp_path):
    X, Y = data.X[::3], data.Y[::3]                      # 25 pairs x 8 outputs = 200 > 80
    gp = make_regressor("convolution_gp", max_joint=80, restarts=0, max_iter=20).fit(X, Y)
    assert [len(b[0]) for b in gp.blocks] == [3, 3, 2]
    C = gp.matrices()["output_covariance"]
    assert C[0, 5] == 0 and C[0, 1] != 0                 # coupling only within a block
    back = Regressor.load(gp.save(tmp_path / "gp.npz"))
    np.testing.assert_array_equal(back.predict(data.X[1::3]), gp.predict(data.X[1::3]))
    assert rmse(gp.predict(data.X[1::3]), data.Y[1::3]) < 0.75 * np.sqrt(((data.Y[1::3] - Y.mean(0)) ** 2).mean())


def test_gp_likelihood_and_gradient_are_exact():
    rng = np.random.default_rng(0)
    X = rng.normal(size=(25, 4))
    Y = np.tanh(X @ rng.normal(size=(4, 5))) + 0.1 * rng.normal(size=(25, 5))
    g = CoregionalGP(max_iter=0).fit(X, Y)
    th = g.theta_ + rng.normal(0, 0.1, g.theta_.shape)
    g._cache = None
    f, grad = g._nll_grad(th)
    num = np.zeros_like(th)
    for k in range(len(th)):
        e = np.zeros_like(th)
        e[k] = 1e-6
        g._cache = None
        a = g._nll(th + e)
        g._cache = None
        num[k] = (a - g._nll(th - e)) / 2e-6
    assert np.abs(grad - num).max() < 1e-5 * max(1, np.abs(num).max())
    ell, W, kappa, delta = g._unpack(th)
    B = W @ W.T + np.diag(kappa)
    C = np.kron(B, np.exp(-g._R / (2 * ell ** 2))) + np.kron(np.diag(delta), np.eye(25))
    y = g._Yn.T.ravel()
    dense = 0.5 * y @ np.linalg.solve(C, y) + 0.5 * np.linalg.slogdet(C)[1] + 0.5 * len(y) * np.log(2 * np.pi)
    assert f == pytest.approx(dense, rel=1e-9)


def test_gp_is_one_model_over_all_outputs_and_beats_independent_gps_on_held_out_inputs():
    # Eight outputs driven by two shared smooth functions, each seen through heavy noise:
    # the coupled model pools the outputs' evidence, independent GPs cannot.
    rng = np.random.default_rng(3)
    X = rng.uniform(-2, 2, (80, 3))
    f = np.stack([np.sin(X @ [1.0, 0.5, 0.0]), np.cos(X @ [0.0, 0.7, -0.6])], 1)
    A = rng.normal(size=(2, 8))
    Y = f @ A + 0.6 * rng.normal(size=(80, 8))
    held = X[:, 0] > 1.0  # a held-out region of the input space
    coupled = CoregionalGP(select=False).fit(X[~held], Y[~held])
    indep = CoregionalGP(independent=True).fit(X[~held], Y[~held])
    assert coupled.B_.shape == (8, 8)  # every output, jointly
    truth = f[held] @ A
    err_c = np.sqrt(((coupled.predict(X[held]) - truth) ** 2).mean())
    err_i = np.sqrt(((indep.predict(X[held]) - truth) ** 2).mean())
    assert err_c < 0.95 * err_i
    assert coupled.log_marginal_likelihood() > indep.log_marginal_likelihood()
    # The learnt output correlation recovers the true one (A^T A).
    C = A.T @ A
    true_corr = C / np.sqrt(np.outer(np.diag(C), np.diag(C)))
    est = coupled.matrices()["output_correlation"]
    off = ~np.eye(8, dtype=bool)
    assert np.corrcoef(est[off], true_corr[off])[0, 1] > 0.8
    # Saved and loaded, the same predictions.
    again = Regressor.from_arrays(coupled.to_arrays())
    assert np.allclose(again.predict(X[:5]), coupled.predict(X[:5]))


def test_gp_keeps_the_coupling_only_where_held_out_frames_say_so():
    # On the demo's own pairs (pairs reuse target frames) the choice is made by
    # leave-one-target-frame-out; the kept model is the one with the lower error.
    s, t = td.subject(td.SOURCE), td.subject(td.TARGET)
    si, ti = td.pairs()
    X = np.stack([s.params[i].l for i in si])
    Y = np.stack([t.params[j].l for j in ti])
    g = make_regressor("gp").fit(X, Y, groups=ti)
    errs = g.logo_rmse_
    assert g.coupled_ == (errs["coupled"] <= errs["independent"])
    assert np.isfinite(g.predict(X[:3])).all()


@pytest.mark.parametrize("method", ["gp", "ridge", "sparse"])
def test_a_part_with_one_output_is_learnt(method):
    # A target with 8 annotations (wild d0) has a lower-face model of one mode: the GP's
    # start took the diagonal of a 0-d covariance and `train` failed.
    s, t = td.subject(td.SOURCE), td.subject(td.TARGET)
    si, ti = td.pairs()
    X = np.stack([s.params[i].l for i in si])
    Y = np.stack([t.params[j].l for j in ti])[:, :1]
    g = make_regressor(method).fit(X, Y, groups=ti)
    pred = g.predict(X)
    assert pred.shape == (len(X), 1) and np.isfinite(pred).all()
    # It learnt something: better than predicting the mean on its own pairs.
    assert rmse(pred, Y) < 0.9 * float(Y.std())
