"""Gaussian-process mappings: ``gp`` (one multi-output GP over all outputs of a part,
intrinsic coregionalisation), ``convolution_gp`` (the convolution-process covariance, in
output blocks) and ``independent_gp`` (one scikit-learn GP per output, a baseline).
Hyperparameters by maximum marginal likelihood; docs/MAPPING.md gives the covariances.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from aamcore.errors import ModelError
from aamcore.mapping.base import MIN_PAIRS, Regressor, _as_matrix, _check_pairs
from aamcore.threads import single_threaded_blas

__all__ = ["CoregionalGP", "ConvolutionGP", "IndependentGP"]


def _sqdist(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    d = (A ** 2).sum(1)[:, None] + (B ** 2).sum(1)[None, :] - 2 * A @ B.T
    return np.maximum(d, 0.0)


class _ConvKernel:
    """Convolution-process covariance for b outputs and Q shared latent processes,
    plus one independent latent process per output (Boyle & Frean 2005); see
    docs/MAPPING.md.

    theta = [log v (b), log u (Q), s (b*Q), log w (b), log h (b), log noise (b)]:
    v_d = 1/P_d, the width of output d's smoothing kernel; u_q = 1/Lambda_q, that of
    latent q; s the shared amplitudes (signed: outputs may be anti-correlated); w_d
    and h_d width and variance of output d's own (independent) part; noise_d its
    noise variance.  With sigma2 = v_d + v_d' + u_q and
    rho = sqrt((2 v_d + u_q)(2 v_d' + u_q)) / sigma2,
    K_dd'(x, x') = sum_q s_dq s_d'q rho^(a/2) exp(-r^2 / (2 sigma2))
                   + [d = d'] (h_d exp(-r^2 / (2 w_d)) + noise_d [x = x']).
    """

    def __init__(self, b: int, Q: int, a: int):
        self.b, self.Q, self.a = b, Q, a

    def n_params(self):
        return 4 * self.b + self.Q + self.b * self.Q

    def unpack(self, theta):
        b, Q = self.b, self.Q
        v = np.exp(theta[:b])
        u = np.exp(theta[b:b + Q])
        k = b + Q + b * Q
        s = theta[b + Q:k].reshape(b, Q)
        w, h, noise = np.exp(theta[k:k + b]), np.exp(theta[k + b:k + 2 * b]), np.exp(theta[k + 2 * b:])
        return v, u, s, w, h, noise

    def shared(self, theta, R):
        """Amplitude-free shared blocks (b, b, Q, n1, n2), amplitudes (b, b, Q), sigma2."""
        v, u, s = self.unpack(theta)[:3]
        sig2 = v[:, None, None] + v[None, :, None] + u[None, None, :]
        wq = 2 * v[:, None] + u[None, :]                       # (b, Q)
        fac = (np.sqrt(wq[:, None, :] * wq[None, :, :]) / sig2) ** (self.a / 2)
        base = fac[..., None, None] * np.exp(-R[None, None, None] / (2 * sig2[..., None, None]))
        return base, s[:, None, :] * s[None, :, :], sig2

    def own(self, theta, R):
        """Independent parts, (b, n1, n2) (noise excluded)."""
        w, h = self.unpack(theta)[3:5]
        return h[:, None, None] * np.exp(-R[None] / (2 * w[:, None, None]))

    def matrix(self, theta, R, noise=False):
        """The covariance between two input sets as a (b n1, b n2) matrix, output-major."""
        base, amp, _ = self.shared(theta, R)
        K = np.einsum("deq,deqij->diej", amp, base)
        own = self.own(theta, R)
        for d in range(self.b):
            K[d, :, d, :] += own[d]
        n1, n2 = R.shape
        K = K.reshape(self.b * n1, self.b * n2)
        if noise:
            K[np.diag_indices_from(K)] += np.repeat(self.unpack(theta)[5], n1) + 1e-8
        return K


def _gp_nll(theta, kern: _ConvKernel, R, y, M):
    """Negative log marginal likelihood and its analytic gradient (checked by finite
    differences in the tests)."""
    import scipy.linalg
    import scipy.linalg.lapack

    b, a = kern.b, kern.a
    v, u, s, w, h, noise = kern.unpack(theta)
    K = kern.matrix(theta, R, noise=True)
    c, info = scipy.linalg.lapack.dpotrf(K, lower=1, clean=1)
    if info != 0:
        return 1e25, np.zeros_like(theta)
    alpha = scipy.linalg.cho_solve((c, True), y, check_finite=False)
    nll = 0.5 * y @ alpha + np.log(np.diag(c)).sum() + 0.5 * len(y) * np.log(2 * np.pi)
    # dL/dtheta = 0.5 tr((alpha alpha^T - K^-1) dK/dtheta): contract A with each block.
    Kinv, info = scipy.linalg.lapack.dpotri(c, lower=1)
    Kinv = np.tril(Kinv) + np.tril(Kinv, -1).T
    A = (np.outer(alpha, alpha) - Kinv).reshape(b, M, b, M)
    base, amp, sig2 = kern.shared(theta, R)
    # d log(base) / d sigma2 = -(a/2) / sigma2 + r^2 / (2 sigma2^2)
    dls = -(a / 2) / sig2[..., None, None] + R[None, None, None] / (2 * sig2[..., None, None] ** 2)
    cb = np.einsum("diej,deqij->deq", A, base)
    ch = np.einsum("diej,deqij->deq", A, base * dls)
    cg, chs = cb * amp, ch * amp
    wq = 2 * v[:, None] + u[None, :]
    g_logv = ((a / 2) * (v[:, None] / wq)[:, None, :] * cg + v[:, None, None] * chs).sum(axis=(1, 2))
    g_logu = 0.5 * ((a / 4) * u[None, None, :] * (1 / wq[:, None, :] + 1 / wq[None, :, :]) * cg
                    + u[None, None, :] * chs).sum(axis=(0, 1))
    g_s = np.einsum("deq,eq->dq", cb, s)
    Add = np.einsum("didj->dij", A)
    own = kern.own(theta, R)
    g_logh = 0.5 * (Add * own).sum(axis=(1, 2))
    g_logw = 0.5 * (Add * own * R[None] / (2 * w[:, None, None])).sum(axis=(1, 2))
    g_noise = 0.5 * noise * np.einsum("dii->d", Add)
    grad = np.concatenate([g_logv, g_logu, g_s.ravel(), g_logw, g_logh, g_noise])
    return nll, -grad


class ConvolutionGP(Regressor):
    """Multi-output GP with a convolution-process covariance (Boyle & Frean 2005;
    Alvarez & Lawrence 2008), hyperparameters by maximum marginal likelihood.

    scikit-learn's GaussianProcessRegressor treats outputs independently (no
    cross-covariances), hence this small implementation.  Inputs are centred and
    divided by one global scale (so distances stay shape-space distances), outputs
    centred and scaled per column.  The joint covariance is (M b)^2; when M b
    exceeds ``max_joint`` the outputs are split into consecutive blocks, each its
    own multi-output GP (cross-covariances only within a block).

    Parameters
    ----------
    n_latent : int
        Q, the number of shared latent processes (each output also has its own).
    restarts : int
        Random restarts of L-BFGS-B after the first (data-driven) start.
    max_iter : int
        L-BFGS-B iterations per start (bounds the runtime).
    init : ndarray, optional
        Starting hyperparameters ``theta_`` (e.g. of a fit on more pairs); one start
        only is then made.  With ``max_iter=0`` they are kept as they are and only
        the posterior is computed.
    """

    method = "convolution_gp"

    def __init__(self, n_latent: int = 1, restarts: int = 0, max_iter: int = 40, init=None,
                 seed: int = 0, max_joint: int = 600, split=None):
        super().__init__()
        self.n_latent, self.restarts, self.max_iter = n_latent, restarts, max_iter
        self.init, self.seed, self.max_joint = init, seed, max_joint
        self.split = split
        self.blocks: list = []  # list of (output indices, theta, alpha (M*b_k,))

    def fit(self, X, Y, groups=None):
        """Learn hyperparameters and posterior from the pairs (``groups`` unused:
        the marginal likelihood, not cross-validation, sets the hyperparameters)."""
        X, Y = _check_pairs(X, Y)
        M = len(X)
        self.n_in, self.n_out = X.shape[1], Y.shape[1]
        self.x_mean = X.mean(0)
        self.x_scale = float(np.sqrt(((X - self.x_mean) ** 2).sum(1).mean())) or 1.0
        self.y_mean = Y.mean(0)
        self.y_scale = Y.std(0)
        self.y_scale[self.y_scale <= 0] = 1.0
        self.Xn = (X - self.x_mean) / self.x_scale
        Yn = self._Yn = (Y - self.y_mean) / self.y_scale
        R = _sqdist(self.Xn, self.Xn)
        if self.split is not None:
            split = [np.asarray(i, dtype=int) for i in self.split]
        else:
            split = np.array_split(np.arange(self.n_out), int(np.ceil(M * self.n_out / self.max_joint)))
        inits: list = [None] * len(split)
        if self.init is not None:
            given = self.init if isinstance(self.init, (list, tuple)) else [self.init]
            if len(given) != len(split):
                raise ModelError(f"gp init has hyperparameters for {len(given)} output blocks, "
                                 f"this gp has {len(split)}")
            inits = [np.asarray(g, dtype=np.float64).ravel() for g in given]
            for g, idx in zip(inits, split, strict=True):
                if len(g) != self._kernel(len(idx)).n_params():
                    raise ModelError(f"gp init has {len(g)} hyperparameters, this gp needs "
                                     f"{self._kernel(len(idx)).n_params()}")
        self.blocks = []
        for idx, init in zip(split, inits, strict=True):
            theta, _ = self._optimise(R, Yn[:, idx], init)
            self.blocks.append((idx, theta, self._alpha(theta, R, Yn[:, idx])))
        self.theta_ = self.blocks[0][1] if len(self.blocks) == 1 else None
        return self

    def _kernel(self, b):
        return _ConvKernel(b, min(self.n_latent, b), self.n_in)

    def _start_theta(self, Yb, rng, jitter: bool):
        b = Yb.shape[1]
        Q = self._kernel(b).Q
        # Shared amplitudes along the leading eigenvectors of the output covariance
        # (small, and not zero: s = 0 is a stationary point of the likelihood); most
        # of each output's variance starts in its own part.
        ev, V = np.linalg.eigh(np.atleast_2d(np.cov(Yb.T)))
        s = 0.5 * V[:, ::-1][:, :Q] * np.sqrt(np.maximum(ev[::-1][:Q], 1e-3))
        logv, logu = np.full(b, np.log(0.25)), np.full(Q, np.log(0.5))
        logw, logh, logn = np.full(b, np.log(1.0)), np.full(b, np.log(0.6)), np.full(b, np.log(0.1))
        if jitter:
            logv, logu, logw, logh, logn = (x + rng.normal(0, 0.7, x.shape) for x in (logv, logu, logw, logh, logn))
            s = s * rng.uniform(0.5, 1.5, s.shape) * rng.choice([-1, 1], Q)
        return np.concatenate([logv, logu, s.ravel(), logw, logh, logn])

    @staticmethod
    def _bounds(b, Q):
        width, amp = (np.log(1e-4), np.log(1e3)), (np.log(1e-6), np.log(10.0))
        return [width] * (b + Q) + [(-10.0, 10.0)] * (b * Q) + [width] * b + [amp] * (2 * b)

    def _optimise(self, R, Yb, init):
        import scipy.optimize  # lazily: the transfer path never imports scipy

        M, b = Yb.shape
        kern = self._kernel(b)
        y = Yb.T.ravel()                      # output-major: y[d*M + i]
        rng = np.random.default_rng(self.seed)
        if init is not None:
            starts, n_restarts = [init], 0
        else:
            starts, n_restarts = [self._start_theta(Yb, rng, False)], self.restarts
        starts += [self._start_theta(Yb, rng, True) for _ in range(n_restarts)]
        if self.max_iter == 0 and init is not None:      # fixed hyperparameters: posterior only
            self.nll_ = None
            return starts[0], None
        best = None
        # Matrices of a few hundred rows: BLAS threads cost more than they give
        # (4x slower on a busy 2-core machine), so one thread while optimising.
        with single_threaded_blas():
            for th0 in starts:
                res = scipy.optimize.minimize(_gp_nll, th0, args=(kern, R, y, M), jac=True, method="L-BFGS-B",
                                              bounds=self._bounds(b, kern.Q), options={"maxiter": self.max_iter})
                if best is None or res.fun < best[1]:
                    best = (res.x, float(res.fun))
        assert best is not None  # there is always a first start
        self.nll_ = best[1]
        return best

    def _alpha(self, theta, R, Yb):
        import scipy.linalg

        K = self._kernel(Yb.shape[1]).matrix(theta, R, noise=True)
        with single_threaded_blas():
            return scipy.linalg.cho_solve(scipy.linalg.cho_factor(K, lower=True), Yb.T.ravel())

    def log_marginal_likelihood(self, theta=None) -> float:
        """Log marginal likelihood of the (normalised) training pairs at ``theta``
        (default: the fitted hyperparameters).  Needs a one-block fit in this session."""
        if len(self.blocks) != 1 or getattr(self, "_Yn", None) is None:
            raise ModelError("log_marginal_likelihood needs a gp fitted (as one block) in this session")
        idx, th, _ = self.blocks[0]
        theta = th if theta is None else np.asarray(theta, dtype=np.float64)
        R = _sqdist(self.Xn, self.Xn)
        return -_gp_nll(theta, self._kernel(len(idx)), R, self._Yn.T.ravel(), len(self.Xn))[0]

    def predict(self, X):
        X = self._check_fitted_input(X)
        R = _sqdist((X - self.x_mean) / self.x_scale, self.Xn)
        out = np.zeros((len(X), self.n_out))
        for idx, theta, alpha in self.blocks:
            out[:, idx] = (self._kernel(len(idx)).matrix(theta, R) @ alpha).reshape(len(idx), len(X)).T
        return self.y_mean + out * self.y_scale

    def matrices(self):
        """``W``: mean Jacobian of the predictive mean over the training inputs (b x a),
        an effective linear sensitivity; ``output_covariance``: K_dd'(x, x) without
        noise (b x b, target units; zero across blocks); ``output_correlation``; and
        ``coupling``: the shared amplitudes s (b x Q) of the first block."""
        b, M = self.n_out, len(self.Xn)
        W, C = np.zeros((b, self.n_in)), np.zeros((b, b))
        R = _sqdist(self.Xn, self.Xn)
        diff = self.Xn[:, None, :] - self.Xn[None, :, :]        # (M, M, a)
        for idx, theta, alpha in self.blocks:
            kern = self._kernel(len(idx))
            base, amp, sig2 = kern.shared(theta, R)
            own = kern.own(theta, R)
            w = kern.unpack(theta)[3]
            al = alpha.reshape(len(idx), M)
            # d/dx* exp(-|x* - x_j|^2 / (2 s2)) = -(x* - x_j) / s2 * exp(...)
            wts = np.einsum("deq,deqkj,ej->dkj", amp / sig2, base, al) + own / w[:, None, None] * al[:, None, :]
            J = -np.einsum("dkj,kja->da", wts, diff) / M
            W[idx] = J * (self.y_scale[idx, None] / self.x_scale)
            C[np.ix_(idx, idx)] = kern.matrix(theta, np.zeros((1, 1)))
        C = C * np.outer(self.y_scale, self.y_scale)
        sd = np.sqrt(np.maximum(np.diag(C), 1e-300))
        coupling = self._kernel(len(self.blocks[0][0])).unpack(self.blocks[0][1])[2]
        return {"W": W, "output_covariance": C, "output_correlation": C / np.outer(sd, sd),
                "coupling": coupling}

    def _arrays(self):
        sizes = np.array([len(i) for i, _, _ in self.blocks])
        return {"x_mean": self.x_mean, "x_scale": np.array(self.x_scale), "y_mean": self.y_mean,
                "y_scale": self.y_scale, "X_train": self.Xn, "n_latent": np.array(self.n_latent),
                "block_sizes": sizes, "theta": np.concatenate([t for _, t, _ in self.blocks]),
                "alpha": np.concatenate([a for _, _, a in self.blocks])}

    @classmethod
    def _from(cls, arrays):
        reg = cls(n_latent=int(arrays["n_latent"]))
        reg.x_mean = np.asarray(arrays["x_mean"], dtype=np.float64)
        reg.x_scale = float(arrays["x_scale"])
        reg.y_mean = np.asarray(arrays["y_mean"], dtype=np.float64)
        reg.y_scale = np.asarray(arrays["y_scale"], dtype=np.float64)
        reg.Xn = np.asarray(arrays["X_train"], dtype=np.float64)
        reg.n_in = reg.Xn.shape[1]
        theta, alpha = np.asarray(arrays["theta"], float), np.asarray(arrays["alpha"], float)
        M, start, ti, ai = len(reg.Xn), 0, 0, 0
        for bk in np.asarray(arrays["block_sizes"], dtype=int):
            n_t = reg._kernel(bk).n_params()
            reg.blocks.append((np.arange(start, start + bk), theta[ti:ti + n_t], alpha[ai:ai + bk * M]))
            start, ti, ai = start + bk, ti + n_t, ai + bk * M
        if ti != len(theta) or ai != len(alpha) or start != len(reg.y_mean):
            raise ModelError("corrupt mapping file: gp block sizes do not match the stored parameters")
        reg.theta_ = reg.blocks[0][1] if len(reg.blocks) == 1 else None
        return reg


class CoregionalGP(Regressor):
    """Multi-output GP over ALL outputs of a part jointly: the intrinsic coregionalisation
    model (ICM), exact (the ``gp`` method; docs/MAPPING.md).

    ``cov(f_d(x), f_e(x')) = B_de k(x, x')`` with ``k`` a squared exponential of length
    ``ell`` on the normalised inputs and ``B = W W^T + diag(kappa)`` (``W``: ``b x Q``
    shared amplitudes, ``kappa``: each output's own variance), plus per-output noise
    ``delta_d``.  This is the convolution-process covariance of :class:`ConvolutionGP`
    with the output smoothing kernels' widths tied (every output sees the latent processes
    through one input kernel); in exchange the ``(M b) x (M b)`` covariance
    ``B (x) K + diag(delta) (x) I`` is handled exactly through two small
    eigendecompositions, ``K = V S V^T`` (``M x M``) and
    ``D^-1/2 B D^-1/2 = U L U^T`` (``b x b``):

        log|C| = M sum log delta + sum_id log(1 + L_d S_i),
        y^T C^-1 y = sum_id (V^T Y D^-1/2 U)_id^2 / (1 + L_d S_i),

    so one likelihood costs ``O(M^3 + b^3)`` and all the demo's ~10 outputs of a face part
    (``M b`` ~ 1000 joint rows) are one GP, trained in about a second.  Hyperparameters
    ``(log ell, W, log kappa, log delta)`` by maximum marginal likelihood (L-BFGS-B; the
    eigendecomposition of ``K`` is reused by every step that keeps ``ell``).

    Parameters
    ----------
    rank : int or None
        Q, the rank of the shared part of ``B`` (None: ``b``, a full coregionalisation).
    max_iter : int
        L-BFGS-B iterations (0 with ``init``: keep those hyperparameters, posterior only).
    prior : (b, a) ndarray, optional
        A linear mean function ``x W0^T`` (e.g. Theobald's map): the GP models the residual.
    init : ndarray, optional
        Starting hyperparameters (``theta_`` of another fit).
    independent : bool
        No shared part (``W = 0``, ``B`` diagonal): independent GPs, one per output, that
        share the input length scale: the baseline showing what the coupling gains.
    select : bool
        With ``groups`` (the pairs' target frames), fit both the coupled and the independent
        model and keep the one with the lower leave-one-group-out error (``coupled_`` says
        which): the marginal likelihood always prefers the coupling, but with ~100 pairs
        reusing ~36 target frames a full ``B`` over 27 upper-face outputs fits the repeated
        targets and predicts held-out frames worse (docs/MAPPING.md).
    """

    _cache: Any = None  # (ell, eigendecomposition of the input kernel, ...) of the last length scale

    method = "gp"

    def __init__(self, rank=None, max_iter: int = 100, prior=None, seed: int = 0, init=None,
                 independent: bool = False, select: bool = True):
        super().__init__()
        self.select = bool(select)
        self.rank, self.max_iter, self.seed = rank, max_iter, seed
        self.independent = bool(independent)
        self.shared_start = 0.8
        self.init = None if init is None else np.asarray(init, dtype=np.float64).ravel()
        self.prior = None if prior is None else _as_matrix(prior, "prior W0")

    # ---------------------------------------------------------------- likelihood
    def _unpack(self, theta):
        b, Q = self.n_out, self._Q
        ell = np.exp(theta[0])
        W = theta[1:1 + b * Q].reshape(b, Q)
        kappa = np.exp(theta[1 + b * Q:1 + b * Q + b])
        delta = np.exp(theta[1 + b * Q + b:])
        return ell, W, kappa, delta

    def _eig_k(self, ell):
        key = float(ell)
        if self._cache is None or self._cache[0] != key:
            K = np.exp(-self._R / (2 * ell ** 2))
            S, V = np.linalg.eigh(K)
            # diag(V^T dK/dlog(ell) V), for the length scale's gradient.
            P = V.T @ (K * self._R / ell ** 2) @ V
            self._cache = (key, np.maximum(S, 0.0), V, V.T @ self._Yn, K, np.diag(P).copy(), K * self._R / ell ** 2)
        return self._cache[1:]

    def _nll(self, theta):
        return self._nll_grad(theta)[0]

    def _nll_grad(self, theta):
        """Negative log marginal likelihood and its analytic gradient (docs/MAPPING.md)."""
        ell, W, kappa, delta = self._unpack(theta)
        S, V, VtY, K, Pdiag, P = self._eig_k(ell)
        B = W @ W.T + np.diag(kappa)
        di = 1 / np.sqrt(delta)
        L, U = np.linalg.eigh(B * np.outer(di, di))
        L = np.maximum(L, 0.0)
        M, b = len(S), self.n_out
        den = 1 + S[:, None] * L[None, :]                      # (M, b): 1 + s_i l_f
        Z = (VtY * di) @ U / den
        nll = float(0.5 * (Z * Z * den).sum() + 0.5 * (M * np.log(delta).sum() + np.log(den).sum())
                    + 0.5 * M * b * np.log(2 * np.pi))
        A = (V @ Z @ U.T) * di                                  # C^-1 y as (M, b)
        Ut = U * di[:, None]                                    # D^-1/2 U
        om = 1 / den
        # dNLL/dB = (G - A^T K A) / 2, G_de = tr(C^-1_de K) = sum_f Ut_df Ut_ef sum_i s_i om_if
        G = (Ut * (S @ om)) @ Ut.T
        dB = 0.5 * (G - A.T @ K @ A)
        g_W = 2 * dB @ W
        g_kappa = np.diag(dB) * kappa
        # dNLL/d delta_d = (tr(C^-1_dd) - |a_d|^2) / 2
        g_delta = 0.5 * ((Ut ** 2) @ om.sum(0) - (A ** 2).sum(0)) * delta
        # dNLL/d log ell = (sum_f l_f q_f - tr(B A^T P A)) / 2, q_f = sum_i om_if (V^T P V)_ii
        g_ell = 0.5 * (L @ (Pdiag @ om) - np.sum(B * (A.T @ P @ A)))
        return nll, np.concatenate([[g_ell], g_W.ravel(), g_kappa, g_delta])

    def fit(self, X, Y, groups=None):
        """Learn hyperparameters and the posterior (``groups``: see ``select``)."""
        if self.select and groups is not None and self.init is None and not self.independent:
            X, Y = _check_pairs(X, Y)
            opts = dict(rank=self.rank, max_iter=self.max_iter, prior=self.prior, seed=self.seed, select=False)
            fits = [CoregionalGP(**opts).fit(X, Y), CoregionalGP(independent=True, **opts).fit(X, Y)]
            errs = [f._logo_rmse(X, Y, groups) for f in fits]
            best = fits[int(np.argmin(errs))]
            self.__dict__.update(best.__dict__)
            self.select, self.logo_rmse_ = True, {"coupled": errs[0], "independent": errs[1]}
            return self
        X, Y = _check_pairs(X, Y)
        self.n_in, self.n_out = X.shape[1], Y.shape[1]
        if self.prior is not None:
            if self.prior.shape != (Y.shape[1], X.shape[1]):
                raise ModelError(f"prior W0 is {self.prior.shape}, the pairs need {(Y.shape[1], X.shape[1])}")
            Y = Y - X @ self.prior.T
        self.x_mean = X.mean(0)
        self.x_scale = float(np.sqrt(((X - self.x_mean) ** 2).sum(1).mean())) or 1.0
        self.y_mean, self.y_scale = Y.mean(0), Y.std(0)
        self.y_scale[self.y_scale <= 0] = 1.0
        self.Xn = (X - self.x_mean) / self.x_scale
        self._Yn = (Y - self.y_mean) / self.y_scale
        self._R = _sqdist(self.Xn, self.Xn)
        self._cache = None
        b = self.n_out
        self._Q = Q = 0 if self.independent else (b if self.rank is None else max(1, min(int(self.rank), b)))
        # Start: 80 % of the output covariance shared (its leading Q eigenvectors), the rest
        # each output's own, a fifth as noise; unit length scale (inputs have unit RMS norm).
        # atleast_2d: a part with one output (a subject with few annotations) has a 0-d cov.
        cov = np.atleast_2d(np.cov(self._Yn.T, bias=True))
        ev, E = np.linalg.eigh(cov)
        ev, E = ev[::-1], E[:, ::-1]
        W0 = E[:, :Q] * np.sqrt(np.maximum(self.shared_start * ev[:Q], 1e-4))
        kappa0 = np.maximum(0.8 * np.diag(cov) - (W0 ** 2).sum(1), 0.05)
        theta0 = np.concatenate([[0.0], W0.ravel(), np.log(kappa0), np.log(np.full(b, 0.2))])
        bounds = ([(np.log(0.05), np.log(20.0))] + [(-10.0, 10.0)] * (b * Q)
                  + [(np.log(1e-4), np.log(10.0))] * b + [(np.log(1e-4), np.log(10.0))] * b)
        if self.init is not None:
            if len(self.init) != len(theta0):
                raise ModelError(f"gp init has {len(self.init)} hyperparameters, this gp needs {len(theta0)}")
            theta0 = self.init
        if self.max_iter > 0:
            import scipy.optimize

            # 100 x 100 eigendecompositions: BLAS threads cost more than they give here.
            with single_threaded_blas():
                res = scipy.optimize.minimize(self._nll_grad, theta0, jac=True, method="L-BFGS-B", bounds=bounds,
                                              options={"maxiter": self.max_iter})
            theta = res.x
        else:
            theta = theta0
        self.theta_ = theta
        self.nll_ = self._nll(theta)
        ell, W, kappa, delta = self._unpack(theta)
        self.ell_, self.B_, self.delta_ = float(ell), W @ W.T + np.diag(kappa), delta
        self.A_ = self._solve(self._Yn)
        self._cache = None
        return self

    @property
    def coupled_(self) -> bool:
        return not self.independent

    def _logo_rmse(self, X, Y, groups) -> float:
        """RMSE (parameter units) of leave-one-group-out predictions at these hyperparameters."""
        groups = np.asarray(groups)
        sq, n = 0.0, 0
        for g in np.unique(groups):
            out = groups == g
            if out.all() or (~out).sum() < MIN_PAIRS:
                continue
            h = CoregionalGP(rank=self.rank, prior=self.prior, init=self.theta_, max_iter=0,
                             independent=self.independent, select=False).fit(X[~out], Y[~out])
            sq += float(((h.predict(X[out]) - Y[out]) ** 2).sum())
            n += int(out.sum())
        return float(np.sqrt(sq / max(n, 1)))

    def _solve(self, Yn):
        """``C^-1 vec(Yn)`` as an ``(M, b)`` matrix, through the two eigendecompositions."""
        S, V = self._eig_k(self.ell_)[:2]
        di = 1 / np.sqrt(self.delta_)
        L, U = np.linalg.eigh(self.B_ * np.outer(di, di))
        Z = ((V.T @ Yn) * di) @ U / (1 + S[:, None] * np.maximum(L, 0)[None, :])
        return (V @ Z @ U.T) * di

    def log_marginal_likelihood(self, theta=None) -> float:
        if getattr(self, "_R", None) is None:
            raise ModelError("log_marginal_likelihood needs a gp fitted in this session")
        self._cache = None
        return -self._nll(self.theta_ if theta is None else np.asarray(theta, float))

    def predict(self, X):
        X = self._check_fitted_input(X)
        Kx = np.exp(-_sqdist((X - self.x_mean) / self.x_scale, self.Xn) / (2 * self.ell_ ** 2))
        out = self.y_mean + (Kx @ self.A_ @ self.B_.T) * self.y_scale
        if self.prior is not None:
            out = out + X @ self.prior.T
        return out

    def matrices(self):
        """``W``: mean Jacobian of the predictive mean over the training inputs (b x a);
        ``output_covariance`` (B in target units), ``output_correlation``."""
        K = np.exp(-_sqdist(self.Xn, self.Xn) / (2 * self.ell_ ** 2))
        diff = self.Xn[:, None, :] - self.Xn[None, :, :]                 # (M, M, a)
        G = self.A_ @ self.B_.T                                          # (M, b)
        J = -np.einsum("kj,kja,jd->da", K, diff, G) / (self.ell_ ** 2 * len(self.Xn))
        W = J * (self.y_scale[:, None] / self.x_scale)
        if self.prior is not None:
            W = W + self.prior
        C = self.B_ * np.outer(self.y_scale, self.y_scale)
        sd = np.sqrt(np.maximum(np.diag(C), 1e-300))
        return {"W": W, "output_covariance": C, "output_correlation": C / np.outer(sd, sd)}

    def _arrays(self):
        a = {"kind": np.array("icm"), "independent": np.array(self.independent), "x_mean": self.x_mean,
             "x_scale": np.array(self.x_scale),
             "y_mean": self.y_mean, "y_scale": self.y_scale, "X_train": self.Xn, "ell": np.array(self.ell_),
             "B": self.B_, "delta": self.delta_, "A": self.A_, "theta": self.theta_}
        if self.prior is not None:
            a["prior"] = self.prior
        return a

    @classmethod
    def _from(cls, arrays):
        if "kind" not in arrays:  # a file of the earlier block-wise convolution gp
            return ConvolutionGP._from(arrays)
        reg = cls(prior=arrays["prior"] if "prior" in arrays else None, independent=bool(arrays["independent"]))
        reg.x_mean = np.asarray(arrays["x_mean"], float)
        reg.x_scale = float(arrays["x_scale"])
        reg.y_mean, reg.y_scale = np.asarray(arrays["y_mean"], float), np.asarray(arrays["y_scale"], float)
        reg.Xn = np.asarray(arrays["X_train"], float)
        reg.ell_, reg.B_ = float(arrays["ell"]), np.asarray(arrays["B"], float)
        reg.delta_, reg.A_ = np.asarray(arrays["delta"], float), np.asarray(arrays["A"], float)
        reg.theta_ = np.asarray(arrays["theta"], float)
        b = len(reg.y_mean)
        if reg.B_.shape != (b, b) or reg.A_.shape != (len(reg.Xn), b):
            raise ModelError("corrupt mapping file: gp B / A do not match the outputs")
        return reg


class IndependentGP(Regressor):
    """Baseline: one scikit-learn GaussianProcessRegressor per output
    (Constant * RBF + White), same input/output normalisation as :class:`ConvolutionGP`;
    what the paper calls multi-kriging, blind to dependencies between outputs."""

    method = "independent_gp"

    def __init__(self, restarts: int = 1, seed: int = 0):
        super().__init__()
        self.restarts, self.seed = restarts, seed

    @staticmethod
    def _base_kernel():
        from sklearn.gaussian_process.kernels import RBF, ConstantKernel, WhiteKernel
        return ConstantKernel(1.0, (1e-3, 1e3)) * RBF(1.0, (1e-2, 1e2)) + WhiteKernel(0.1, (1e-6, 10.0))

    def fit(self, X, Y, groups=None):
        from sklearn.gaussian_process import GaussianProcessRegressor
        X, Y = _check_pairs(X, Y)
        self.n_in, self.n_out = X.shape[1], Y.shape[1]
        self.x_mean = X.mean(0)
        self.x_scale = float(np.sqrt(((X - self.x_mean) ** 2).sum(1).mean())) or 1.0
        self.y_mean, self.y_scale = Y.mean(0), Y.std(0)
        self.y_scale[self.y_scale <= 0] = 1.0
        self.Xn, self.Yn = (X - self.x_mean) / self.x_scale, (Y - self.y_mean) / self.y_scale
        self.gps = [GaussianProcessRegressor(self._base_kernel(), n_restarts_optimizer=self.restarts,
                                             random_state=self.seed).fit(self.Xn, self.Yn[:, d])
                    for d in range(self.n_out)]
        return self

    def predict(self, X):
        X = self._check_fitted_input(X)
        Xs = (X - self.x_mean) / self.x_scale
        return self.y_mean + np.column_stack([g.predict(Xs) for g in self.gps]) * self.y_scale

    def matrices(self):
        return {"W": np.zeros((self.n_out, self.n_in)), "output_covariance": np.diag(self.y_scale ** 2)}

    def _arrays(self):
        return {"x_mean": self.x_mean, "x_scale": np.array(self.x_scale), "y_mean": self.y_mean,
                "y_scale": self.y_scale, "X_train": self.Xn, "Y_train": self.Yn,
                "thetas": np.stack([g.kernel_.theta for g in self.gps])}

    @classmethod
    def _from(cls, arrays):
        from sklearn.gaussian_process import GaussianProcessRegressor
        reg = cls()
        reg.x_mean = np.asarray(arrays["x_mean"], dtype=np.float64)
        reg.x_scale = float(arrays["x_scale"])
        reg.y_mean = np.asarray(arrays["y_mean"], dtype=np.float64)
        reg.y_scale = np.asarray(arrays["y_scale"], dtype=np.float64)
        reg.Xn, reg.Yn = np.asarray(arrays["X_train"], float), np.asarray(arrays["Y_train"], float)
        # Refitting with the stored hyperparameters and no optimiser reproduces the posterior exactly.
        reg.gps = [GaussianProcessRegressor(cls._base_kernel().clone_with_theta(th), optimizer=None)
                   .fit(reg.Xn, reg.Yn[:, d]) for d, th in enumerate(np.asarray(arrays["thetas"], float))]
        return reg
