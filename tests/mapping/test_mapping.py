"""Tests of aamcore.mapping.base on real paired parameters (tests/mapping_data.py).

The data: lower-face PCA parameters of GRID s1 (a = 22) and s23 (b = 8), 75 pairs
(every frame of s1 pripzn with its nearest s23 priazn frame by mouth opening and
width; 27 distinct target frames).
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.optimize
import scipy.sparse

from aamcore.errors import AamError, ModelError
from aamcore.mapping.base import (
    Regressor,
    _ConvKernel,
    _gp_nll,
    _sqdist,
    leave_one_out,
    load_regressor,
    loo_exclusion_masks,
    make_regressor,
    point_rmse,
    resolve_method,
    rmse,
    theobald_shape_map,
    theobald_texture_map,
)
from mapping_data import pair_data


@pytest.fixture(scope="module")
def data():
    return pair_data()


def _split(d):
    """Held-out split used for the GP comparison: train on pairs of source frames
    0-49, test on source frames 55-74; training pairs whose target frame is also a
    test target are dropped (the same rule as the leave-one-out exclusion), and the
    5-frame gap keeps neighbouring source frames apart."""
    te = np.arange(55, 75)
    test_targets = {d.target_ids[i] for i in te}
    tr = np.array([i for i in range(50) if d.target_ids[i] not in test_targets])
    return tr, te


@pytest.fixture(scope="module")
def gp_split(data):
    tr, te = _split(data)
    # The thorough setting (restarts, long optimisation): what this comparison is about.
    gp = make_regressor("convolution_gp", restarts=2, max_iter=150).fit(data.X[tr], data.Y[tr])
    ind = make_regressor("independent_gp", restarts=0).fit(data.X[tr], data.Y[tr])
    return tr, te, gp, ind


def test_data_are_real_and_correlated(data):
    assert data.X.shape == (75, 22) and data.Y.shape == (75, 8)
    assert len(set(data.target_ids)) == 27
    # The leading source and target modes (jaw / mouth opening) are strongly correlated.
    assert abs(np.corrcoef(data.X[:, 0], data.Y[:, 0])[0, 1]) > 0.9


# ----------------------------------------------------------------------------- ridge
def test_ridge_equals_closed_form_eq3(data):
    reg = make_regressor("ridge").fit(data.X, data.Y)
    lam = reg.lambda_
    assert lam > 0
    Xc, Yc = data.X - data.X.mean(0), data.Y - data.Y.mean(0)
    # Eq. 3 in the paper's layout: columns are pairs.
    XL, YL = Xc.T, Yc.T
    W = YL @ XL.T @ np.linalg.inv(XL @ XL.T + lam * np.eye(XL.shape[0]))
    np.testing.assert_allclose(reg.matrices()["W"], W, rtol=1e-8, atol=1e-12)
    np.testing.assert_allclose(reg.predict(data.X[:5]), data.Y.mean(0) + Xc[:5] @ W.T, rtol=1e-8, atol=1e-12)
    # lambda came from cross-validation, not a constant: a different fold layout
    # (groups = target frames) chooses from the same grid but the fit is still Eq. 3.
    fixed = make_regressor("ridge", lam=10 * lam).fit(data.X, data.Y)
    assert not np.allclose(fixed.matrices()["W"], W)


# ----------------------------------------------------------------------------- sparse
def _qp_solution(Xc, y, lam):
    """Independent solution of Eq. 6: w = w+ - w-, w+/- >= 0, by L-BFGS-B."""
    a = Xc.shape[1]
    G, c = Xc.T @ Xc, Xc.T @ y

    def f(z):
        w = z[:a] - z[a:]
        r = Xc @ w - y
        g = 2 * (G @ w - c)
        return r @ r + lam * z.sum(), np.concatenate([g + lam, -g + lam])

    res = scipy.optimize.minimize(f, np.zeros(2 * a), jac=True, method="L-BFGS-B",
                                  bounds=[(0, None)] * (2 * a),
                                  options={"maxiter": 50_000, "ftol": 1e-16, "gtol": 1e-14, "maxcor": 50})
    return res.x[:a] - res.x[a:], res.fun


def test_sparse_objective_matches_independent_qp(data):
    reg = make_regressor("sparse").fit(data.X, data.Y)
    lam = reg.lambda_
    Xc, Yc = data.X - data.X.mean(0), data.Y - data.Y.mean(0)
    W = reg.matrices()["W"]
    for i in range(Yc.shape[1]):
        w = W[i]
        obj = np.sum((Xc @ w - Yc[:, i]) ** 2) + lam * np.abs(w).sum()      # Eq. 5
        _, qp = _qp_solution(Xc, Yc[:, i], lam)
        assert abs(obj - qp) <= 1e-6 * abs(qp), (i, obj, qp)


def test_sparse_is_sparser_than_ridge(data):
    Ws = make_regressor("sparse").fit(data.X, data.Y).matrices()["W"]
    Wr = make_regressor("ridge").fit(data.X, data.Y).matrices()["W"]
    assert np.count_nonzero(Wr) == Wr.size            # ridge: dense
    assert np.count_nonzero(Ws) <= 0.5 * Ws.size      # lasso: at least half the weights are exactly 0
    assert np.count_nonzero(Ws) > 0


# ----------------------------------------------------------------------------- gp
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


# ----------------------------------------------------------------------------- mean
def test_mean_predicts_training_mean(data):
    reg = make_regressor("mean").fit(data.X, data.Y)
    np.testing.assert_array_equal(reg.predict(data.X[:4]), np.tile(data.Y.mean(0), (4, 1)))


# ----------------------------------------------------------------------------- theobald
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


# ----------------------------------------------------------------------------- LOO
def test_exclusion_masks_hand_made():
    src = [("a", 0), ("a", 1), ("a", 5), ("b", 1), ("a", 3)]
    tgt = [("t", 0), ("t", 1), ("t", 0), ("t", 2), ("u", 0)]
    m = loo_exclusion_masks(src, tgt, window=2)
    expected = np.array([
        # 0  1  2  3  4
        [1, 1, 1, 0, 0],   # pair 0: a1 within 2 frames, pair 2 shares target t:0
        [1, 1, 0, 0, 1],   # pair 1: a0, a3 within 2
        [1, 0, 1, 0, 1],   # pair 2: target t:0 (pair 0), a3 within 2 of a5
        [0, 0, 0, 1, 0],   # pair 3: other clip, own target
        [0, 1, 1, 0, 1],   # pair 4: a1 and a5 within 2 of a3
    ], dtype=bool)
    np.testing.assert_array_equal(m, expected)
    only_targets = np.eye(5, dtype=bool)
    only_targets[0, 2] = only_targets[2, 0] = True         # window 0: shared target frames only
    np.testing.assert_array_equal(loo_exclusion_masks(src, tgt, window=0), only_targets)


def test_every_learnt_method_beats_mean_in_leave_one_out(data, gp_split):
    args = (data.X, data.Y, data.source_ids, data.target_ids)
    res = {m: leave_one_out(m, *args) for m in ("mean", "ridge", "sparse")}
    # gp: hyperparameters of the split fit held fixed (max_iter=0), posterior recomputed
    # for every held-out pair; a full re-optimisation per pair takes minutes.
    res["gp"] = leave_one_out("convolution_gp", *args, init=gp_split[2].theta_, max_iter=0)
    for m in ("ridge", "sparse", "gp"):
        assert res[m].rmse < 0.75 * res["mean"].rmse, {k: r.rmse for k, r in res.items()}
    # Exclusion is active: shared target frames remove more than the 5-frame window.
    assert res["mean"].n_train.min() < 75 - 5
    # With an identity "reconstruction" the RMSE is the parameter RMSE.
    r = leave_one_out("mean", *args, reconstruct=lambda p: p)
    assert r.rmse == pytest.approx(rmse(r.predictions, data.Y)) == pytest.approx(res["mean"].rmse)


def test_leave_one_out_reconstructed_units(data):
    rec = lambda P: (data.tgt_mean.ravel() + P @ data.tgt_components).reshape(len(P), -1, 2)  # noqa: E731
    r = leave_one_out("mean", data.X, data.Y, data.source_ids, data.target_ids, reconstruct=rec)
    # Orthonormal basis: coordinate RMSE over the 34 points = parameter error norm / sqrt(68).
    per_pair = np.linalg.norm(r.predictions - data.Y, axis=1) / np.sqrt(68)
    np.testing.assert_allclose(r.per_pair, per_pair, rtol=1e-9)
    assert point_rmse(rec(r.predictions), rec(data.Y)) == pytest.approx(np.sqrt(2) * r.rmse)


def test_leave_one_out_with_too_few_training_pairs(data):
    src = [("a", i) for i in range(5)]
    tgt = [("t", 0)] * 5                     # every pair shares one target frame
    with pytest.raises(ModelError, match="leaves 0 pairs"):
        leave_one_out("ridge", data.X[:5], data.Y[:5], src, tgt)


# ----------------------------------------------------------------------------- persistence
def test_save_load_round_trip_gives_identical_predictions(data, gp_split, tmp_path):
    tr, te, gp, _ = gp_split
    W = theobald_shape_map(data.src_mean, data.src_components, data.tgt_mean, data.tgt_components)
    regs = {m: make_regressor(m).fit(data.X, data.Y) for m in ("ridge", "sparse", "mean")}
    regs["theobald"] = make_regressor("theobald", W=W).fit(data.X, data.Y)
    regs["convolution_gp"] = gp
    regs["independent_gp"] = make_regressor("independent_gp", restarts=0).fit(data.X[:20, :4], data.Y[:20, :3])
    for m, reg in regs.items():
        path = reg.save(tmp_path / f"{m}.npz")
        back = Regressor.load(path)
        assert back.method == m
        Xq = data.X[te][:, :reg.n_in]
        np.testing.assert_array_equal(back.predict(Xq), reg.predict(Xq))
        for k, v in reg.matrices().items():
            np.testing.assert_allclose(back.matrices()[k], v, rtol=1e-12, atol=1e-15)


def test_corrupt_and_foreign_files_raise_model_error(data, tmp_path):
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"not a zip file")
    with pytest.raises(ModelError, match="bad.npz"):
        load_regressor(bad)
    with pytest.raises(ModelError, match="not found"):
        load_regressor(tmp_path / "missing.npz")
    np.savez(tmp_path / "foreign.npz", format=np.array("something else"))
    with pytest.raises(ModelError, match="not a mapping file"):
        load_regressor(tmp_path / "foreign.npz")
    arrays = make_regressor("ridge").fit(data.X, data.Y).to_arrays()
    del arrays["W"]
    np.savez(tmp_path / "truncated.npz", **arrays)
    with pytest.raises(ModelError, match="corrupt"):
        load_regressor(tmp_path / "truncated.npz")


# ----------------------------------------------------------------------------- bad input
@pytest.mark.parametrize("method", ["ridge", "sparse", "gp", "independent_gp", "mean"])
def test_bad_inputs_raise_model_error(data, method):
    X, Y = data.X[:10], data.Y[:10]
    with pytest.raises(ModelError, match="at least 3"):
        make_regressor(method).fit(X[:2], Y[:2])
    with pytest.raises(ModelError, match="rows"):
        make_regressor(method).fit(X, Y[:9])
    Xn = X.copy()
    Xn[4, 2] = np.nan
    with pytest.raises(ModelError, match="NaN"):
        make_regressor(method).fit(Xn, Y)
    with pytest.raises(ModelError, match="2-D"):
        make_regressor(method).fit(X[:, 0], Y)
    with pytest.raises(ModelError, match="not been fitted"):
        make_regressor(method).predict(X)


def test_wrong_predict_width_unknown_method_and_options(data):
    reg = make_regressor("ridge").fit(data.X, data.Y)
    with pytest.raises(ModelError, match="22 source parameters"):
        reg.predict(data.X[:, :5])
    with pytest.raises(ModelError, match="unknown mapping method"):
        make_regressor("cubic")
    with pytest.raises(ModelError, match="bad option"):
        make_regressor("ridge", alpha=3)
    with pytest.raises(ModelError, match="needs W"):
        make_regressor("theobald").fit(data.X, data.Y)
    assert issubclass(ModelError, AamError)


def test_resolve_method_texture_falls_back_to_sparse():
    assert resolve_method("gp", "lower") == "gp"
    assert resolve_method("gp", "texture") == "sparse"
    assert resolve_method("gp", "texture", gp_texture=True) == "gp"
    assert resolve_method("ridge", "texture") == "ridge"
    with pytest.raises(ModelError):
        resolve_method("gp", "eyes")
