"""ridge, sparse and mean (aamcore.mapping.linear) on real paired parameters
(tests/mapping_data.py) and on synthetic data."""

from __future__ import annotations

import numpy as np
import scipy.optimize

from aamcore.mapping.base import Regressor, make_regressor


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


# ----------------------------------------------------------------------------- mean
def test_mean_predicts_training_mean(data):
    reg = make_regressor("mean").fit(data.X, data.Y)
    np.testing.assert_array_equal(reg.predict(data.X[:4]), np.tile(data.Y.mean(0), (4, 1)))


def test_sparse_prior_is_where_a_large_penalty_leads():
    rng = np.random.default_rng(0)
    X = rng.normal(size=(60, 5))
    W0 = rng.normal(size=(3, 5))
    Y = X @ W0.T + 0.1 * rng.normal(size=(60, 3))
    strong = make_regressor("sparse", lam=1e6, prior=W0).fit(X, Y)
    assert np.allclose(strong.W, W0)
    plain = make_regressor("sparse", lam=1e6).fit(X, Y)
    assert np.allclose(plain.W, 0)
    # Round trip through the file format (a prior-fitted W is a plain linear map).
    again = Regressor.from_arrays(strong.to_arrays())
    assert np.allclose(again.predict(X[:4]), strong.predict(X[:4]))
