"""Fitting an AAM to an image: Simultaneous Inverse Compositional and a fast project-out fitter.

Both fitters are inverse-compositional Lucas-Kanade algorithms over the piecewise-affine
warp of the model's reference frame (Matthews & Baker 2004; Baker, Gross & Matthews 2003,
CMU-RI-TR-03-35), run coarse to fine over the model's pyramid levels (half then full
resolution), on grey raw pixels.  They are written here because no maintained library
implements them on numpy 2 (menpofit needs numpy 1); every per-pixel operation is a numpy
matrix product or a ``cv2.remap``.

Notation (per level): ``N`` mask pixels, ``n = 4 + k`` warp parameters (4 similarity +
``k`` non-rigid shape modes, one orthonormal basis), ``m`` grey appearance modes.

``"sic"`` — Simultaneous Inverse Compositional.  Linearises the appearance *and* the warp
around the current appearance ``A(λ) = A0 + Σ λ_i A_i``; the steepest-descent images of the
warp use the gradient of ``A(λ)``, so they are rebuilt every iteration.  The Gauss-Newton
system ``[J A]^T [J A] [Δp; Δλ] = [J A]^T e`` is solved through the Schur complement: ``A``
is orthonormal, so its block of the Hessian is the identity and
``(J^T J - (A^T J)^T (A^T J)) Δp = J^T e - (A^T J)^T A^T e``, ``Δλ = A^T e - (A^T J) Δp``.
Cost per iteration ``O(n m N + n² N)`` (the products ``A^T J`` and ``J^T J``), never the
``O((n + m)² N)`` of the dense system.

``"fast"`` — project-out inverse compositional, made robust for raw pixels.  Only the
leading appearance modes (``po_modes``, 8 by default) plus a constant (bias) are projected
out of the template's steepest-descent images, so that the Hessian stays well conditioned
(projecting out all ~50 modes removes most of the warp directions: menpofit's project-out
with 51 modes reached a mean NME of 0.049 on these data).  The error is normalised for
gain and bias before the update.  Steepest descent images, Hessian and the update matrix
``R = H^-1 SD^T`` are precomputed once per model: ``O(n N)`` per iteration.  The fast
fitter ends with ``sic_polish`` (1 by default) SIC iterations at full resolution, which
brings it to SIC's accuracy at a fraction of SIC's cost.

Warp composition: the usual Matthews-Baker approximation for piecewise-affine warps.  The
reference vertices are displaced by the inverse incremental warp (``-Φ Δp`` to first order),
each is mapped through the current warp with the affine map of every triangle it belongs
to, the results are averaged, and the new shape is projected back onto the shape model
(similarity + non-rigid modes).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from aamcore.errors import ModelError
from aamcore.model.aam import AAM, face_level, level_features, points_from_level, points_to_level, rms_radius
from aamcore.model.shape import similarity_basis
from aamcore.threads import single_threaded_blas

ALGORITHMS = ("sic", "fast")

#: A fit whose :attr:`FitResult.score` is at most this is trusted.
GOOD_SCORE = 1.0
#: Per-fit bounds on the similarity (relative to the initial shape): the face's RMS size
#: may change by at most this factor and its centre move by at most ``MAX_SHIFT`` times
#: its size.  A step that leaves them is rejected like one that raises the residual.
MAX_SCALE_CHANGE = 1.35
MAX_SHIFT = 0.8
#: Step halvings tried before a level stops on a rejected step.
MAX_HALVINGS = 3
#: Relative rise of the fast fitter's project-out error still accepted.
PO_SLACK = 0.03
#: The score's scales: a fit is trusted while its residual is at most ``RESIDUAL_LIMIT``
#: times the model's leave-one-out residual and its shape at most ``SHAPE_LIMIT`` sigma
#: (RMS over the modes) from the mean.
RESIDUAL_LIMIT = 4.0
SHAPE_LIMIT = 2.5



@dataclass
class FitResult:
    """Outcome of one fit.

    Attributes
    ----------
    points : (68, 2) ndarray
        Fitted landmarks (frame pixels).
    p : (k,) ndarray
        Non-rigid shape parameters of the full-face model.
    similarity : (4,) ndarray
        ``(scale, rotation, tx, ty)`` of the full-face model.
    errors : (n_iters,) ndarray
        RMS residual (grey levels, 0-255) at each iteration, all levels in order; the
        last entry is at full resolution.
    n_iters : int
        Iterations run over all levels.
    converged : bool
        True when the last level stopped on its convergence test before ``max_iters``.
    error : float
        RMS residual of the final shape at full resolution (after fitting the appearance).
    """

    points: np.ndarray
    p: np.ndarray
    similarity: np.ndarray
    errors: np.ndarray
    n_iters: int
    converged: bool
    error: float = float("nan")
    level_iters: tuple = ()
    #: ``error`` divided by the model's typical residual on frames it was not built from
    #: (leave-one-out residuals of the training textures, see ``FittingLevel.loo_residuals``):
    #: ~1 on a good fit of an unseen frame, >2 on a poor one.
    residual_ratio: float = float("nan")
    #: RMS of the non-rigid parameters in standard deviations, ``sqrt(mean((p / sigma)^2))``:
    #: ~1 over training shapes; every parameter pinned at the ±3 sigma clamp gives 3.
    shape_distance: float = float("nan")
    #: Steps rejected (residual rose or the shape jumped out of bounds) over all levels.
    rejected: int = 0
    #: ``max(residual_ratio / 2, shape_distance / 2)``: below 1 a fit is trusted (see
    #: :data:`GOOD_SCORE`); a caller (tracking) re-initialises above it.
    score: float = float("nan")


# --------------------------------------------------------------------------- per level
class _Level:
    """Precomputed data of one pyramid level (built once per model)."""

    def __init__(self, aam: AAM, index: int, po_modes: int):
        lv = aam.levels[index]
        ref = lv.reference
        self.scale = lv.scale
        self.ref = ref
        self.W = ref.blend_matrix  # sparse (N, n): pixel positions = W @ shape in ~0.05 ms
        self.N = ref.n_pixels
        app = lv.appearance
        # Feature channels per pixel (grey 1, IGO 2); vectors are channel-major (C*N,).
        self.C = len(app.mean) // self.N
        self.D = self.C * self.N
        C = self.C
        s0 = ref.shape
        n = len(s0)
        # Warp basis in reference coordinates: 4 orthonormal similarity directions of the
        # reference shape + the (orthonormal, orthogonal to them) non-rigid modes.
        basis = np.concatenate([similarity_basis(s0 - s0.mean(0)), aam.full.components], 0)
        self.basis = basis  # (P, 2n)
        self.P = len(basis)
        phi = basis.reshape(self.P, n, 2)
        # dW/dp at p = 0 for each pixel: barycentric blend of its triangle's vertex bases.
        J = np.einsum("nk,pnkd->ndp", ref.barycentric, phi[:, ref.pixel_vertices])  # (N, 2, P)
        J = np.tile(J, (C, 1, 1))  # every channel moves with its pixel: (D, 2, P)
        self.Jx = np.ascontiguousarray(J[:, 0]).astype(np.float32)
        self.Jy = np.ascontiguousarray(J[:, 1]).astype(np.float32)
        self.A0 = app.mean.astype(np.float32)
        self.A = app.components.astype(np.float32)  # (m, D), orthonormal
        self.m = len(self.A)
        imgs = np.concatenate([app.mean[None], app.components], 0).reshape(-1, self.N)  # per channel
        grads = ref.gradient(imgs).reshape(self.m + 1, self.D, 2)  # (m+1, D, 2)
        self.G0 = grads[0].astype(np.float32)
        self.G = np.ascontiguousarray(grads[1:].reshape(self.m, -1)).astype(np.float32)  # (m, 2D)
        # SIC's costly product A^T SD(λ) is linear in λ: SD(λ) = SD_0 + Σ λ_i SD_i with SD_i
        # the steepest-descent images of appearance image i.  Precomputing
        # T_i = A^T SD_i ((m+1) products of O(m N n), ~0.1 s per model) turns the per-iteration
        # O(n m N) product into an O(m² n) combination.
        T = np.empty((self.m + 1, self.m, self.P), dtype=np.float64)
        for i in range(self.m + 1):
            sdi = grads[i][:, 0, None] * J[:, 0] + grads[i][:, 1, None] * J[:, 1]
            T[i] = app.components @ sdi
        self.T0 = T[0].astype(np.float32)
        self.T = T[1:].reshape(self.m, -1).astype(np.float32)  # (m, m*P)

        # Warp composition data: inverse reference edge matrices per triangle and the
        # vertex-triangle incidence (each vertex averages its triangles' affine maps).
        tri = ref.triangles
        e = np.stack([s0[tri[:, 1]] - s0[tri[:, 0]], s0[tri[:, 2]] - s0[tri[:, 0]]], 2)  # (T, 2, 2)
        self.tri = tri
        self.einv = np.linalg.inv(e)
        inc = np.zeros((n, len(tri)))
        for k in range(3):
            inc[tri[:, k], np.arange(len(tri))] = 1
        self.incidence = inc / inc.sum(1, keepdims=True)

        # Project-out data (fast fitter): steepest descent images of the mean template with
        # the constant and the leading po_modes appearance modes projected out.
        k = min(po_modes, self.m)
        Q = np.concatenate([np.ones((1, self.D)) / np.sqrt(self.D), app.components[:k]], 0)
        Q, _ = np.linalg.qr(Q.T)
        self.Q = Q.T.astype(np.float32)  # (k+1, N) orthonormal
        sd = grads[0][:, 0, None] * J[:, 0] + grads[0][:, 1, None] * J[:, 1]  # (N, P)
        sd_po = sd - Q @ (Q.T @ sd)
        H = sd_po.T @ sd_po
        self.R = np.linalg.solve(H, sd_po.T).astype(np.float32)  # (P, N)
        # Gain normalisation of the project-out error: the norm of the template's
        # projected-out part is what the image's should match.
        a0 = app.mean - Q @ (Q.T @ app.mean)
        self.a0_po = a0.astype(np.float32)

    # ------------------------------------------------------------------ pieces
    def sample(self, img: np.ndarray, s: np.ndarray) -> np.ndarray:
        """Feature image under shape ``s`` (level coords), in mask order: (C*N,) float32."""
        p = (self.W @ s).astype(np.float32)  # barycentric blend of the pixel's vertices
        out = cv2.remap(img, p[None, :, 0], p[None, :, 1], cv2.INTER_LINEAR,
                        borderMode=cv2.BORDER_REPLICATE)[0]
        return out if out.ndim == 1 else np.ascontiguousarray(out.T).reshape(-1)

    def compose(self, s: np.ndarray, dp: np.ndarray) -> np.ndarray:
        """Current shape ``s`` composed with the inverse of the incremental warp ``dp``."""
        tri = self.tri
        s0 = s[tri[:, 0]]
        d1 = s[tri[:, 1]] - s0
        d2 = s[tri[:, 2]] - s0
        # Linear part of each triangle's reference -> frame affine map: [d1 d2] @ E^-1.
        ei = self.einv
        L = d1[:, :, None] * ei[:, None, 0, :] + d2[:, :, None] * ei[:, None, 1, :]  # (T, 2, 2)
        Lv = (self.incidence @ L.reshape(len(tri), 4)).reshape(-1, 2, 2)
        delta = -(dp @ self.basis).reshape(-1, 2)
        return s + (Lv @ delta[:, :, None])[:, :, 0]

    def sic_step(self, iw: np.ndarray, lam: np.ndarray, n_active: int | None = None):
        """One SIC Gauss-Newton step; returns (dp, new lambda, rms error).

        ``n_active`` limits the update to the leading warp parameters (the similarity
        first: a rigid start widens the basin of convergence).
        """
        P = self.P if n_active is None else n_active
        e = iw - self.A0 - lam @ self.A
        g = self.G0 + (lam @ self.G).reshape(self.D, 2)
        sd = g[:, 0, None] * self.Jx[:, :P] + g[:, 1, None] * self.Jy[:, :P]  # (N, P)
        asd = (self.T0 + (lam @ self.T).reshape(self.m, self.P))[:, :P]  # A^T SD, (m, P)
        ae = self.A @ e
        H = (sd.T @ sd).astype(np.float64) - asd.T.astype(np.float64) @ asd
        b = (sd.T @ e).astype(np.float64) - asd.T.astype(np.float64) @ ae
        dp = _solve(H, b)
        dlam = ae - asd @ dp.astype(np.float32)
        if P < self.P:
            dp = np.concatenate([dp, np.zeros(self.P - P)])
        return dp, lam + dlam, float(np.sqrt((e.astype(np.float64) ** 2).mean()))

    def sic_prepare(self, iw: np.ndarray):
        """Appearance projection of a sampled texture: ``(e, lambda, rms)``.

        ``lambda = A^T (iw - A0)`` (A orthonormal) and the residual left after it, the
        quantity SIC minimises; computed once per accepted iterate and reused by the step.
        """
        e = iw - self.A0
        lam = self.A @ e
        r2 = max(float(e.astype(np.float64) @ e) - float(lam.astype(np.float64) @ lam), 0.0)
        return e, lam, float(np.sqrt(r2 / self.D))

    def sic_step_projected(self, e: np.ndarray, lam: np.ndarray, n_active: int | None = None):
        """SIC Gauss-Newton step at the projected appearance ``lam`` (see :meth:`sic_prepare`).

        With ``lam = A^T e`` the residual ``r = e - A lam`` is orthogonal to the modes, so
        ``A^T r = 0`` and ``SD^T r = SD^T e - (A^T SD)^T lam``: no reconstruction is needed.
        """
        P = self.P if n_active is None else n_active
        g = self.G0 + (lam @ self.G).reshape(self.D, 2)
        sd = g[:, 0, None] * self.Jx[:, :P] + g[:, 1, None] * self.Jy[:, :P]  # (N, P)
        asd = (self.T0 + (lam @ self.T).reshape(self.m, self.P))[:, :P].astype(np.float64)
        H = (sd.T @ sd).astype(np.float64) - asd.T @ asd
        b = (sd.T @ e).astype(np.float64) - asd.T @ lam.astype(np.float64)
        dp = _solve(H, b)
        if P < self.P:
            dp = np.concatenate([dp, np.zeros(self.P - P)])
        return dp

    def po_step(self, iw: np.ndarray):
        """One project-out step; returns (dp, rms project-out error)."""
        e = iw - self.A0
        # Gain/bias: fit e ~ g*A0 + c in the projected-out space, so a brighter or darker
        # face does not drive the warp.  (c is handled by Q's constant row.)
        q = self.Q @ e
        r = e - q @ self.Q
        iw_po = r + self.a0_po
        gain = float(iw_po @ self.a0_po) / float(self.a0_po @ self.a0_po)
        r = iw_po / max(gain, 1e-3) - self.a0_po
        dp = (self.R @ r).astype(np.float64)
        return dp, float(np.sqrt((r.astype(np.float64) ** 2).mean()))

    def appearance(self, iw: np.ndarray) -> np.ndarray:
        return (self.A @ (iw - self.A0)).astype(np.float32)

    def rms(self, iw: np.ndarray, lam: np.ndarray | None = None) -> float:
        """RMS residual after fitting the appearance (projection on all modes)."""
        e = iw - self.A0
        if lam is None:
            lam = self.A @ e
        r = e - lam @ self.A
        return float(np.sqrt((r.astype(np.float64) ** 2).mean()))


# --------------------------------------------------------------------------- fitter
class Fitter:
    """A reusable fitter: the per-model precomputation is done once, here.

    Parameters
    ----------
    aam : AAM
    algorithm : {"sic", "fast"}
    max_iters : int or sequence of int
        Iterations per level (coarse to fine); an int applies to every level.
        Defaults: SIC ``(20, 10)``, fast ``(30, 15)``.
    tol : float, optional
        Convergence test: stop a level when the mean vertex displacement of an update is
        below ``10 * tol`` level pixels, or (SIC) the RMS error changed by less than ``tol``
        relative.  Default 0.01 for SIC, 0.02 for fast.
    po_modes : int
        Appearance modes projected out by the fast fitter.
    sic_polish : int
        SIC iterations the fast fitter runs at full resolution after project-out.
    clip_std : float
        Non-rigid parameters are kept within ``±clip_std`` standard deviations at every
        composition (0 disables).
    rigid_iters : int
        SIC only: the first iterations of the coarsest level update the similarity alone.
    """

    def __init__(self, aam: AAM, algorithm: str = "sic", max_iters=None, tol: float | None = None,
                 po_modes: int = 8, sic_polish: int = 1, clip_std: float = 3.0, rigid_iters: int = 0):
        if algorithm not in ALGORITHMS:
            raise ModelError(f"unknown fitting algorithm {algorithm!r}; use one of {', '.join(ALGORITHMS)}")
        self.aam = aam
        self.algorithm = algorithm
        n = len(aam.levels)
        if max_iters is None:
            max_iters = (20, 10) if algorithm == "sic" else (30, 15)
        if np.ndim(max_iters) == 0:
            max_iters = (int(max_iters),) * n
        max_iters = tuple(int(v) for v in max_iters)
        if len(max_iters) != n:
            max_iters = (max_iters[-1],) * n
        self.max_iters = max_iters
        # The fast fitter's last SIC step does the fine alignment, so its project-out
        # levels may stop earlier (measured on GRID: same NME, ~30 % fewer iterations).
        self.tol = (1e-2 if algorithm == "sic" else 2e-2) if tol is None else float(tol)
        self.sic_polish = sic_polish
        self.clip_std = clip_std
        self._lim = clip_std * np.sqrt(aam.full.eigenvalues) if clip_std else None
        self.rigid_iters = rigid_iters
        mean = aam.full.mean - aam.full.mean.mean(0)
        self._mean_c = mean[:, 0] + 1j * mean[:, 1]
        self._mean_norm2 = float(np.vdot(self._mean_c, self._mean_c).real)
        self._mean_flat = mean.ravel()
        self._comps = aam.full.components
        self._sigma = np.sqrt(aam.full.eigenvalues)
        self._model_radius = rms_radius(aam.reference.shape)
        self._unseen_residual = aam.levels[-1].unseen_residual
        self._features = getattr(aam, "fit_features", "grey")
        with single_threaded_blas():
            self.levels = [_Level(aam, i, po_modes) for i in range(n)]

    def fit(self, image: np.ndarray, initial_points: np.ndarray, max_iters=None) -> FitResult:
        """Fit the model to ``image`` starting from ``initial_points``.

        Parameters
        ----------
        image : (H, W, 3) uint8 RGB or (H, W) grey ndarray
        initial_points : (68, 2) ndarray
            Starting shape in frame pixels (a face-box placement, the previous frame...).
        max_iters : int or sequence, optional
            Overrides the fitter's iterations per level for this call.

        Returns
        -------
        FitResult
        """
        with single_threaded_blas():
            return self._fit(image, initial_points, max_iters)

    def _fit(self, image, initial_points, max_iters):
        pts = np.asarray(initial_points, dtype=np.float64)
        if pts.shape != self.aam.full.mean.shape or not np.isfinite(pts).all():
            raise ModelError(f"initial points must be a finite {self.aam.full.mean.shape} array")
        if np.ptp(pts, axis=0).min() < 2.0:
            raise ModelError("initial points are degenerate (they span under 2 pixels in x or y)")
        image = np.asarray(image)
        if image.ndim not in (2, 3) or image.dtype != np.uint8 or min(image.shape[:2]) < 8:
            raise ModelError(f"image must be an (H, W, 3) uint8 RGB array, got {image.dtype} {image.shape}")
        iters = self.max_iters if max_iters is None else (
            (int(max_iters),) * len(self.levels) if np.ndim(max_iters) == 0 else tuple(max_iters))
        errors, level_iters = [], []
        converged = False
        rejected = 0
        s_frame = self._project(pts)
        # Similarity bounds of this fit, from its start (frame pixels).
        c0, r0 = s_frame.mean(0), rms_radius(s_frame)
        final_err = float("nan")
        for li, lv in enumerate(self.levels):
            # Each level fits on a crop around the current shape, scaled so that the face
            # matches the model's reference (model.face_level, as at build time).
            img, origin, f = face_level(image, s_frame, lv.scale, self._model_radius)
            img = level_features(img, self._features)
            s = points_to_level(s_frame - origin, f)
            bounds = (points_to_level(c0[None] - origin, f)[0], r0 * f[0])
            last = li == len(self.levels) - 1
            if self.algorithm == "sic":
                s, errs, conv, final_err, rej = self._run_sic(lv, img, s, iters[li], bounds,
                                                              self.rigid_iters if li == 0 else 0)
            else:
                s, errs, conv, final_err, rej = self._run_po(lv, img, s, iters[li], bounds,
                                                             self.sic_polish if last else 0)
            errors += errs
            rejected += rej
            level_iters.append(len(errs))
            converged = conv
            s_frame = points_from_level(s, f) + origin
        if not np.isfinite(s_frame).all():  # cannot happen (every step is checked); never return it
            s_frame = self._project(pts)
        p, sim = self.aam.full.project(s_frame)
        ratio = final_err / self._unseen_residual if self._unseen_residual > 0 else float("inf")
        dist = float(np.sqrt(np.mean((p / self._sigma) ** 2))) if len(p) else 0.0
        if not np.isfinite(ratio):
            ratio = float("inf")
        score = max(ratio / RESIDUAL_LIMIT, dist / SHAPE_LIMIT)
        return FitResult(points=s_frame, p=p, similarity=sim, errors=np.asarray(errors),
                         n_iters=len(errors), converged=converged, error=final_err,
                         level_iters=tuple(level_iters), residual_ratio=float(ratio),
                         shape_distance=dist, rejected=rejected, score=float(score))

    def residual(self, image: np.ndarray, points: np.ndarray) -> float:
        """RMS grey residual of the model at ``points`` (full-resolution level, after
        fitting the appearance), sampled as a fit samples it; no fitting."""
        pts = np.asarray(points, dtype=np.float64)
        lv = self.levels[-1]
        img, origin, f = face_level(np.asarray(image), pts, lv.scale, self._model_radius)
        img = level_features(img, self._features)
        return lv.sic_prepare(lv.sample(img, points_to_level(pts - origin, f)))[2]

    # ------------------------------------------------------------------ internals
    def _project(self, s: np.ndarray) -> np.ndarray:
        """Shape constrained to the model: similarity + non-rigid modes within ±clip_std.

        The same alternation as :meth:`ShapeModel.project` (one round), written with
        complex numbers for the similarity because it runs at every iteration and the
        generic version's small-array overhead would dominate the fast fitter.
        """
        z = s[:, 0] + 1j * s[:, 1]
        zbar = z.sum() / len(z)
        zc = z - zbar
        m = self._mean_c
        w = np.vdot(m, zc) / self._mean_norm2  # similarity (complex scale-rotation)
        aligned = zc / w
        p = self._comps @ (np.stack([aligned.real, aligned.imag], 1).ravel() - self._mean_flat)
        if self._lim is not None:  # clip_std > 0
            p = np.clip(p, -self._lim, self._lim)
        t = self._mean_flat + p @ self._comps
        tc = t[0::2] + 1j * t[1::2]
        w = np.vdot(tc, zc) / np.vdot(tc, tc).real
        out = w * tc + zbar
        return np.stack([out.real, out.imag], 1)

    def _step_size(self, lv: _Level, dp: np.ndarray) -> float:
        return float(np.sqrt(((dp @ lv.basis) ** 2).reshape(-1, 2).sum(1).mean()))

    def _run_sic(self, lv: _Level, img, s, n_iters, bounds, rigid=0):
        """SIC iterations with step halving: a step that raises the residual is halved
        (up to :data:`MAX_HALVINGS` times) and the level stops if none helps."""
        errs = []
        e, lam, err = lv.sic_prepare(lv.sample(img, s))
        conv = False
        rejected = 0
        for it in range(n_iters):
            errs.append(err)
            dp = lv.sic_step_projected(e, lam, 4 if it < rigid else None)
            new, rej = self._accept(lv, img, s, dp, err, bounds, lv.sic_prepare)
            rejected += rej
            if new is None:
                conv = True  # no step lowers the residual: a (local) minimum
                break
            s, (e, lam, new_err) = new
            change = abs(err - new_err)
            err = new_err
            if it >= rigid and (self._step_size(lv, dp) < self.tol * 10 or change < self.tol * errs[-1]):
                conv = True
                break
        return s, errs, conv, err, rejected

    def _run_po(self, lv: _Level, img, s, n_iters, bounds, polish):
        """Project-out iterations with step halving on the project-out error, then
        ``polish`` safeguarded SIC iterations."""
        errs = []
        conv = False
        rejected = 0
        iw = lv.sample(img, s)
        dp, err = lv.po_step(iw)

        def po_eval(iw_new):
            return lv.po_step(iw_new)

        for _ in range(n_iters):
            errs.append(err)
            # The gain-normalised project-out error is not the cost the step minimises
            # exactly: allow it a little slack, reject what is clearly worse.
            new, rej = self._accept(lv, img, s, dp, err, bounds, po_eval, value=lambda r: r[1],
                                    slack=PO_SLACK)
            rejected += rej
            if new is None:
                conv = True
                break
            s_new, (dp_new, err_new) = new
            small = self._step_size(lv, dp) < self.tol * 10
            s, dp, err = s_new, dp_new, err_new
            if small:
                conv = True
                break
        e, lam, err = lv.sic_prepare(lv.sample(img, s))
        for _ in range(polish):
            errs.append(err)
            dp = lv.sic_step_projected(e, lam)
            new, rej = self._accept(lv, img, s, dp, err, bounds, lv.sic_prepare)
            rejected += rej
            if new is None:
                break
            s, (e, lam, err) = new
        return s, errs, conv, err, rejected

    def _accept(self, lv: _Level, img, s, dp, err, bounds, evaluate, value=lambda r: r[2], slack=1e-4):
        """Try the step ``dp`` from ``s``, halving it while it raises the residual.

        Returns ``((new_shape, evaluate(new texture)), halvings)`` or ``(None, halvings)``
        when no step of ``dp / 2**k`` (k <= MAX_HALVINGS) is finite, within the
        similarity bounds and not worse than ``err``.
        """
        for k in range(MAX_HALVINGS + 1):
            new = self._update(lv, s, dp, bounds)
            if new is not None:
                r = evaluate(lv.sample(img, new))
                v = value(r)
                if np.isfinite(v) and v <= err * (1 + slack):
                    return (new, r), k
            dp = dp * 0.5
        return None, MAX_HALVINGS + 1

    def _update(self, lv: _Level, s: np.ndarray, dp: np.ndarray, bounds=None):
        """Composed and re-projected shape, or None when the update broke down.

        A shape that collapses, leaves the finite numbers, or (``bounds``: start centre and
        RMS radius, level pixels) moves or scales beyond :data:`MAX_SHIFT` and
        :data:`MAX_SCALE_CHANGE` is refused; the caller keeps the last good shape.
        """
        if not np.isfinite(dp).all():
            return None
        new = self._project(lv.compose(s, dp))
        if not np.isfinite(new).all() or np.ptp(new, axis=0).min() < 2.0:
            return None
        if bounds is not None:
            c0, r0 = bounds
            r = rms_radius(new)
            if not (r0 / MAX_SCALE_CHANGE <= r <= r0 * MAX_SCALE_CHANGE):
                return None
            if np.hypot(*(new.mean(0) - c0)) > MAX_SHIFT * r0:
                return None
        return new


def _solve(H: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Gauss-Newton update; least squares when the Hessian is singular (a flat image)."""
    try:
        return np.linalg.solve(H, b)
    except np.linalg.LinAlgError:
        return np.linalg.lstsq(H, b, rcond=None)[0]


_FITTERS: dict = {}


def get_fitter(aam: AAM, algorithm: str = "sic") -> Fitter:
    """A cached :class:`Fitter` of ``aam`` (precomputation reused across calls)."""
    key = (id(aam), algorithm)
    f = _FITTERS.get(key)
    if f is None or f.aam is not aam:
        if len(_FITTERS) > 8:
            _FITTERS.clear()
        f = _FITTERS[key] = Fitter(aam, algorithm)
    return f


def fit(aam: AAM, image: np.ndarray, initial_points: np.ndarray, algorithm: str = "sic",
        max_iters=None) -> FitResult:
    """Fit ``aam`` to one image from ``initial_points``.

    Parameters
    ----------
    aam : AAM
    image : (H, W, 3) uint8 RGB ndarray
    initial_points : (68, 2) ndarray
    algorithm : {"sic", "fast"}
        ``"sic"``: Simultaneous Inverse Compositional (the paper's); ``"fast"``: robust
        project-out inverse compositional with one final SIC iteration.
    max_iters : int or sequence of int, optional
        Iterations per pyramid level (coarse to fine); defaults per algorithm.

    Returns
    -------
    FitResult
    """
    if algorithm not in ALGORITHMS:
        raise ModelError(f"unknown fitting algorithm {algorithm!r}; use one of {', '.join(ALGORITHMS)}")
    return get_fitter(aam, algorithm).fit(image, initial_points, max_iters=max_iters)
