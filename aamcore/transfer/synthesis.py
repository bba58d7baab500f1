"""Facial performance transfer: map, place, synthesise, blend (METHOD.md §6; paper §3.1).

For every source frame, its parameters ``(u1, l1, t1)`` and its lower-face scale are mapped
to the target's ``(u2, l2, t2)`` by three regressors, and the target face is rebuilt in a
*target scene* (a target clip frame or a still whose head pose is kept):

1. the upper face ``mean_u + B_u u2`` is placed with the scene's upper-face similarity;
2. the lower face ``mean_l + B_l l2`` is scaled to ``s_u^scene * rbar_t * f`` (see
   :func:`~aamcore.transfer.pose.lower_factor`), then rotated and translated (unit scale) so that its three shared
   points (31, 33, 35) best fit the placed upper face's;
3. the 68-point shape is the upper points plus the lower points not shared;
4. the texture ``mean_t + B_t t2`` is warped from the reference frame onto that shape in the
   scene frame and blended in through the face mask, eroded and blurred by a Gaussian so the
   seam is invisible and every pixel outside the mask is the scene's own.

Steps 1-3 take the lower-face scale and the rigid fit from :mod:`aamcore.transfer.pose`;
step 4 blends through :mod:`aamcore.transfer.blending` (the default) or
:mod:`aamcore.transfer.composite`.  :class:`Transfer` does the per-model work once;
:func:`transfer_frames` streams a clip of any length.  docs/TRANSFER.md gives the formulas
and the choices made.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np

from aamcore.errors import AamError, ModelError
from aamcore.markup import IBUG68
from aamcore.model.aam import AAM, FrameParams
from aamcore.model.shape import apply_similarity
from aamcore.transfer.blending import SceneBlender
from aamcore.transfer.composite import composite
from aamcore.transfer.pose import FACTOR_RANGE, lower_factor, rigid_align

__all__ = [
    "MAP_KEYS", "MOUTH_WIDTH", "TransferError", "TransferResult", "Transfer", "FrameProjector", "project_frames",
    "hold_last", "transfer_frames",
]

#: Keys of the regressor dict: upper shape, lower shape, texture.
MAP_KEYS = ("u", "l", "t")
#: Target faces with outer eye corners farther apart than this (pixels) are synthesised
#: and blended at this size (``Transfer(work_iod=)``): 1080p and larger footage (s18 at
#: 1280x720: 142 px, at 1920x1080: 214, as a 1080x1920 portrait: 313).  The texture
#: model's reference face (9,000 px) is ~65 px between the eye corners, so beyond ~2.5
#: times that a full-resolution synthesis only interpolates it more finely.
WORK_IOD = 160.0


class TransferError(AamError):
    """Transfer inputs that do not fit together (wrong sizes, NaN parameters...)."""


# --------------------------------------------------------------------------- the transfer
@dataclass
class TransferResult:
    """One transferred frame.

    Attributes
    ----------
    image : (H, W, 3) uint8 ndarray
        The scene frame with the synthesised face composited in.
    points : (68, 2) ndarray
        The synthesised shape in the scene frame.
    mask : (H, W) float32 ndarray
        The blending alpha (0 outside the face, 1 in its interior).
    upper, lower : (37, 2), (34, 2) ndarray
        The placed upper and lower faces (``lower`` after the rigid fit on the shared points).
    join_residual : float
        RMS distance (pixels) between the two halves' shared points after the rigid fit.
    lower_factor : float
        The source's lower-face scale factor used.
    """

    image: np.ndarray
    points: np.ndarray
    mask: np.ndarray
    upper: np.ndarray
    lower: np.ndarray
    join_residual: float
    lower_factor: float


class Transfer:
    """A prepared source -> target transfer.

    Parameters
    ----------
    source_aam, target_aam : AAM
    maps : dict
        ``{"u": reg, "l": reg, "t": reg}``; each has ``predict(X (K, a)) -> (K, b)`` mapping
        source to target parameters (:mod:`aamcore.mapping` regressors).
    source_lower_ratio_mean, target_lower_ratio_mean : float
        Mean of ``s_lower / s_upper`` over each subject's training frames
        (:func:`aamcore.transfer.pose.lower_ratios`).
    blur : float
        Gaussian sigma of the mask, as a fraction of the synthesised face's outer-eye-corner
        distance (so the seam scales with the face).
    truncate : float
        Blur kernel radius and mask erosion, in sigmas.
    clip_std : float or None
        Mapped shape parameters are clipped to ``±clip_std`` standard deviations of the
        target's modes (a regressor extrapolating far must not tear the face); None: off.
    factor_range : (float, float) or None
        Limits of the source's lower-face factor (see :func:`aamcore.transfer.pose.lower_factor`).
    lower_scale : {"vertical", "isotropic"}
        How the source's lower-face factor ``f`` is applied: ``"vertical"`` (default)
        stretches the placed lower face by ``f`` along the face's vertical axis only (the
        jaw drop), about its shared points, and leaves the mouth's width to the mapped
        shape; ``"isotropic"`` scales it by ``f`` in both directions (METHOD §6.2 as
        written). Measured with dlib on the demo (docs/TRANSFER.md): isotropic scaling
        makes the mouth widen whenever the jaw drops, so the transferred width follows the
        chin (width r 0.54 / 0.49 vs 0.73 / 0.57 vertical, sparse, bbaf2n / lrbr4n); the
        geometric ``theobald`` map, which carries the source's normalised width faithfully,
        is better isotropic.
    mouth_width : {"mapped", "geometric"}
        ``"mapped"`` (default) keeps the mapped lower-face parameters as they are;
        ``"geometric"`` sets the result's normalised mouth width (48-54 over the outer
        eye-corner distance) to the target's mean width plus the source frame's deviation
        from its own (Theobald's geometric map applied to that one measure), by the
        smallest change of ``l2`` in the target's mode standard deviations that also keeps
        the mapped inner-lip opening and lower-face height (:class:`_MouthGeometry`).
        The pairs of an automatic correspondence carry the lip opening but little of the
        width (docs/TRANSFER.md, "Mouth width").
    eye_opening : {"mapped", "geometric"}
        ``"mapped"`` (default) keeps the mapped upper-face parameters as they are;
        ``"geometric"`` sets each of the result's normalised eye openings (an eye's two
        lid distances over the outer eye-corner distance) to the target's mean opening
        times the source frame's opening relative to its own mean, so that a blink (or a
        wink) closes the target's eyes by the same fraction, by the smallest change of
        ``u2`` in the target's mode standard deviations that keeps the mapped brows and
        eye corners (:class:`_EyeGeometry`).  The pairs carry blinks at a fraction of
        their depth when few target frames blink (wild d3 -> d18: a third;
        docs/TRANSFER.md).
    blender : "scene", None or callable
        How the synthesised face goes into the scene: ``"scene"`` (default) is
        :class:`aamcore.transfer.blending.SceneBlender` (the scene warped onto the new shape, colour
        matched on the ring inside the mask, the scene's skin detail kept); None is the
        plain :func:`aamcore.transfer.composite.composite` of the texture into the untouched
        scene; a callable is used as a ``SceneBlender``.
    work_iod : float or None
        A target face whose outer eye corners lie more than this many pixels apart
        (1080p and larger footage) is synthesised and blended on a copy of its box scaled
        down to this size, the scene warped and its skin detail kept at full resolution
        (:meth:`aamcore.transfer.blending.SceneBlender.blend_reduced`): the model's
        texture has no detail beyond its ~100 px reference face.  None: always at full
        resolution.  Only with a blender that has ``blend_reduced``.
    """

    def __init__(self, source_aam: AAM, target_aam: AAM, maps: dict, source_lower_ratio_mean: float,
                 target_lower_ratio_mean: float, *, blur: float = 0.05, truncate: float = 2.5,
                 clip_std: float | None = 3.0, factor_range=FACTOR_RANGE, blender="scene",
                 lower_scale: str = "vertical", mouth_width: str = "mapped", eye_opening: str = "mapped",
                 work_iod: float | None = WORK_IOD):
        missing = [k for k in MAP_KEYS if k not in maps]
        if missing:
            raise TransferError(f"transfer needs mappings for {', '.join(MAP_KEYS)}; missing {', '.join(missing)}")
        for name, v in (("source", source_lower_ratio_mean), ("target", target_lower_ratio_mean)):
            if not (np.isfinite(v) and v > 0):
                raise TransferError(f"{name} mean lower/upper scale ratio must be a positive number, got {v}")
        self.source, self.target = source_aam, target_aam
        self.maps = dict(maps)
        self.source_ratio = float(source_lower_ratio_mean)
        self.target_ratio = float(target_lower_ratio_mean)
        self.blur, self.truncate = float(blur), float(truncate)
        self.clip_std = clip_std
        self.factor_range = factor_range
        if lower_scale not in ("vertical", "isotropic"):
            raise TransferError(f"lower_scale must be 'vertical' or 'isotropic', got {lower_scale!r}")
        self.lower_scale = lower_scale
        if mouth_width not in MOUTH_WIDTH:
            raise TransferError(f"mouth_width must be one of {', '.join(MOUTH_WIDTH)}, got {mouth_width!r}")
        self.mouth_width = mouth_width
        self._width = _MouthGeometry(source_aam, target_aam, self.source_ratio, self.target_ratio)
        if eye_opening not in EYE_OPENING:
            raise TransferError(f"eye_opening must be one of {', '.join(EYE_OPENING)}, got {eye_opening!r}")
        self.eye_opening = eye_opening
        self._eyes = _EyeGeometry(source_aam, target_aam)
        if blender == "scene":
            blender = SceneBlender()
        self.blender = blender
        if work_iod is not None and not (np.isfinite(work_iod) and work_iod >= 16):
            raise TransferError(f"work_iod must be None or at least 16 pixels, got {work_iod!r}")
        self.work_iod = work_iod

        # Where the shared points sit in each subset, and which lower points fill the
        # 68-point shape (the shared ones come from the upper face, step 3).
        up, lo = np.asarray(target_aam.upper_index), np.asarray(target_aam.lower_index)
        shared = IBUG68.shared
        self._up_index, self._lo_index = up, lo
        self._up_corners = [int(np.flatnonzero(up == i)[0]) for i in (36, 45)]
        self._up_shared = np.array([int(np.flatnonzero(up == i)[0]) for i in shared])
        self._lo_shared = np.array([int(np.flatnonzero(lo == i)[0]) for i in shared])
        only = ~np.isin(lo, shared)
        self._lo_only, self._lo_only_index = np.flatnonzero(only), lo[only]
        # A set, not np.union1d: np.unique imports numpy.ma (~27 ms of every transfer's start-up).
        if len(set(up.tolist()) | set(lo.tolist())) != IBUG68.n_points:
            raise ModelError("the target model's upper and lower faces do not cover all 68 points")
        self._check_dims()
        # float32 copies of the texture model: the instance is one (k, D) product per frame,
        # 8x faster than float64 and exact to far below one grey level.
        tex = target_aam.texture
        self._tex_mean = tex.mean.astype(np.float32)
        self._tex_basis = np.ascontiguousarray(tex.components, dtype=np.float32)
        self._tex_channels = tex.n_channels

    def _check_dims(self):
        want = {"u": (self.source.upper.n_modes, self.target.upper.n_modes),
                "l": (self.source.lower.n_modes, self.target.lower.n_modes),
                "t": (self.source.texture.n_modes, self.target.texture.n_modes)}
        for k, (a, b) in want.items():
            reg = self.maps[k]
            n_in, n_out = getattr(reg, "n_in", None), getattr(reg, "n_out", None)
            if n_in is not None and (n_in, n_out) != (a, b):
                raise TransferError(f"the {k!r} mapping takes {n_in} -> {n_out} parameters, "
                                    f"the models have {a} -> {b}; retrain the mappings")

    # ------------------------------------------------------------------ parameters
    def map(self, params: FrameParams):
        """Target parameters of a source frame: ``(u2, l2, t2, lower factor)``."""
        f = lower_factor(params, self.source_ratio, self.factor_range)
        u2, l2 = self._map_shape(params.u, params.l, f)
        t2 = self._predict("t", params.t)
        return u2, l2, t2, f

    def _map_shape(self, u1, l1, lower_factor: float = 1.0):
        u2, l2 = self._predict("u", u1), self._predict("l", l1)
        if self.mouth_width == "geometric":
            l2 = self._width.corrected(u1, l1, lower_factor, u2, l2)
        if self.eye_opening == "geometric":
            u2 = self._eyes.corrected(u1, u2)
        if self.clip_std is not None:
            u2 = self.target.upper.clipped(u2, self.clip_std)
            l2 = self.target.lower.clipped(l2, self.clip_std)
        return u2, l2

    def _predict(self, key, x):
        x = np.asarray(x, dtype=np.float64)
        if not np.isfinite(x).all():
            raise TransferError(f"source {key!r} parameters have NaN or infinite values")
        return np.asarray(self.maps[key].predict(x[None]), dtype=np.float64)[0]

    # ------------------------------------------------------------------ shape
    def shape(self, u1, l1, lower_factor: float, scene_sim_upper) -> np.ndarray:
        """The synthesised 68-point shape of source parameters, placed in the scene.

        Parameters
        ----------
        u1, l1 : (a,) ndarray
            Source upper and lower shape parameters (mapped here by ``maps["u"]``, ``["l"]``).
        lower_factor : float
            The source's lower-face factor (:func:`aamcore.transfer.pose.lower_factor`).
        scene_sim_upper : (4,) array
            The scene's upper-face similarity under the target's upper model.

        Returns
        -------
        (68, 2) ndarray
        """
        u2, l2 = self._map_shape(u1, l1, lower_factor)
        return self.assemble(u2, l2, lower_factor, scene_sim_upper)[0]

    def assemble(self, u2, l2, lower_factor: float, scene_sim_upper):
        """Steps 1-3 from target parameters: ``(shape (68, 2), upper (37, 2), lower (34, 2), residual)``."""
        sim = np.asarray(scene_sim_upper, dtype=np.float64)
        upper = self.target.upper.instance(u2, sim)
        # Lower face at the scene's scale times the target's typical lower/upper ratio times
        # the source's factor; rotation and position come from the shared points alone.
        iso = self.lower_scale == "isotropic"
        scale = sim[0] * self.target_ratio * (float(lower_factor) if iso else 1.0)
        lower = self.target.lower.instance(l2) * scale
        rigid = rigid_align(lower[self._lo_shared], upper[self._up_shared])
        lower = apply_similarity(lower, rigid)
        if not iso:
            # Stretch by f along the face's vertical (perpendicular to the outer eye
            # corners' line), about the shared points: the jaw drops, the width stays.
            e = upper[self._up_corners[1]] - upper[self._up_corners[0]]
            v = np.array([-e[1], e[0]]) / max(float(np.hypot(*e)), 1e-12)
            c = lower[self._lo_shared].mean(0)
            lower = lower + np.outer(((lower - c) @ v) * (float(lower_factor) - 1.0), v)
        resid = float(np.sqrt(((lower[self._lo_shared] - upper[self._up_shared]) ** 2).sum(1).mean()))
        pts = np.empty((IBUG68.n_points, 2))
        pts[self._up_index] = upper
        pts[self._lo_only_index] = lower[self._lo_only]
        return pts, upper, lower, resid

    def scene_similarity(self, scene_points) -> np.ndarray:
        """The scene's upper-face similarity: its landmarks projected on the target's upper model."""
        pts = np.asarray(scene_points, dtype=np.float64)
        if pts.shape != (IBUG68.n_points, 2) or not np.isfinite(pts).all():
            raise TransferError(f"scene landmarks must be a finite (68, 2) array, got {pts.shape}")
        return self.target.upper.project(pts[self._up_index])[1]

    # ------------------------------------------------------------------ pixels
    def synthesise(self, t2, points, image_size):
        """Step 4a: texture ``t2`` warped onto ``points`` -> ``(float (H, W, 3), coverage (H, W))``."""
        t2 = np.asarray(t2, dtype=np.float32)
        tex = self._tex_mean + t2 @ self._tex_basis[: len(t2)]
        tex = tex.reshape(-1, self._tex_channels)
        return self.target.reference.warp_to_image(tex, points, image_size)

    def sigma(self, points) -> float:
        """Blur sigma (pixels) for a face of landmarks ``points``."""
        iod = float(np.linalg.norm(points[36] - points[45]))
        return max(self.blur * iod, 0.5)

    def frame(self, params: FrameParams, scene_image: np.ndarray, scene_points=None,
              scene_sim_upper=None) -> TransferResult:
        """Transfer one source frame onto one scene frame.

        Parameters
        ----------
        params : FrameParams
            The source frame's parameters (``source_aam.project_frame`` or a fit).
        scene_image : (H, W, 3) uint8 ndarray
        scene_points : (68, 2) ndarray
            The scene frame's landmarks (annotation or track).
        scene_sim_upper : (4,) array, optional
            The scene's upper-face similarity, when already known (a still): then
            ``scene_points`` is only used by the blender (the scene warp; without them the
            scene is not warped).

        Returns
        -------
        TransferResult
        """
        scene_image = np.asarray(scene_image)
        if scene_image.ndim != 3 or scene_image.shape[2] != 3 or scene_image.dtype != np.uint8:
            raise TransferError(f"scene image must be (H, W, 3) uint8 RGB, got {scene_image.shape} {scene_image.dtype}")
        from aamcore.threads import single_threaded_blas

        # One (k, 27000) product per frame: a multi-threaded BLAS took 23 ms for it on a
        # loaded 2-core machine, one thread 1.4 ms.
        with single_threaded_blas():
            return self._frame(params, scene_image, scene_points, scene_sim_upper)

    def _frame(self, params, scene_image, scene_points, scene_sim_upper):
        sim = self.scene_similarity(scene_points) if scene_sim_upper is None else np.asarray(scene_sim_upper, float)
        u2, l2, t2, f = self.map(params)
        pts, upper, lower, resid = self.assemble(u2, l2, f, sim)
        iod = float(np.linalg.norm(pts[36] - pts[45]))
        if self.work_iod is not None and iod > self.work_iod and hasattr(self.blender, "blend_reduced"):
            image, alpha = self.blender.blend_reduced(
                scene_image, scene_points, pts, lambda p, size: self.synthesise(t2, p, size), self.sigma,
                self.work_iod / iod, self.truncate)
        else:
            synth, cover = self.synthesise(t2, pts, scene_image.shape[:2])
            if self.blender is not None:
                image, alpha = self.blender(scene_image, scene_points, synth, cover, pts, self.sigma(pts),
                                            self.truncate)
            else:
                image, alpha = composite(scene_image, synth, cover, self.sigma(pts), self.truncate)
        return TransferResult(image=image, points=pts, mask=alpha, upper=upper, lower=lower,
                              join_residual=resid, lower_factor=f)


#: Ways :class:`Transfer` sets the result's mouth width (its ``mouth_width``).
MOUTH_WIDTH = ("mapped", "geometric")
#: Ways :class:`Transfer` sets the result's eye opening (its ``eye_opening``).
EYE_OPENING = ("mapped", "geometric")


def _differences(index, rows) -> np.ndarray:
    """``(len(rows), len(index))`` weights: each row a difference of points of a subset.

    ``rows``: ``(plus, minus)`` pairs of iBUG point lists; a row is the mean of ``plus``
    minus the mean of ``minus``, in the subset whose points are ``index``.
    """
    pos = {int(i): j for j, i in enumerate(index)}
    C = np.zeros((len(rows), len(index)))
    for r, (plus, minus) in enumerate(rows):
        C[r, [pos[i] for i in plus]] += 1.0 / len(plus)
        C[r, [pos[i] for i in minus]] -= 1.0 / len(minus)
    return C


class _Differences:
    """Difference vectors of a shape model's points, linear in its parameters: ``(r, 2)``.

    ``mean + l @ modes`` for a few points only: the geometric width's step costs 0.08 ms
    a frame this way, 0.25 ms with whole instances (of a ~12 ms frame).
    """

    def __init__(self, model, index, rows):
        C = _differences(index, rows)
        self.n = len(rows)
        self.mean = (C @ np.asarray(model.mean, dtype=np.float64)).reshape(-1)        # (2r,)
        comp = np.asarray(model.components, dtype=np.float64).reshape(model.n_modes, -1, 2)
        self.modes = np.einsum("rn,knd->krd", C, comp).reshape(model.n_modes, -1)     # (k, 2r)

    def __call__(self, params):
        """``(r, 2)`` difference vectors of the shape of ``params`` (its leading modes)."""
        return (self.mean + params @ self.modes[: len(params)]).reshape(self.n, 2)

    def measures(self, params, combine):
        """``(values (m,), Jacobian (m, k))`` of the measures ``lengths @ combine``, the
        lengths of the difference vectors at ``params`` (``combine``: (r, m) weights)."""
        D = self(params)
        n = np.maximum(np.hypot(D[:, 0], D[:, 1]), 1e-12)
        # d|D_r| / d p = modes_r . D_r / |D_r|
        G = (self.modes[: len(params)] * (D / n[:, None]).reshape(-1)).reshape(len(params), -1, 2).sum(-1)
        return n @ combine, combine.T @ G.T


#: A geometric correction never moves a shape parameter beyond this many standard
#: deviations of its mode (or further out than the mapped value already is).
GEOMETRIC_STD = 3.0


def _min_norm_step(J, variances, d) -> np.ndarray:
    """The parameter step of least Mahalanobis norm (mode ``variances``) that moves the
    linearised measures (Jacobian ``J``) by ``d``; lstsq: a model whose few modes cannot
    move one measure apart from the others gets the best compromise."""
    JL = J * variances
    return JL.T @ np.linalg.lstsq(JL @ J.T, d, rcond=1e-10)[0]


def _least_norm_step(J, variances, d, start) -> np.ndarray:
    """:func:`_min_norm_step` from ``start``, shortened to stay plausible.

    The least-norm compromise can be far outside the model: a lower face of
    four modes held by four measures (wild d12, 19 annotations) needed 10-40 standard
    deviations for a small change of width, and clipping each mode back to 3 made a
    torn, implausible face. So the whole step is scaled by the largest factor <= 1 that
    keeps every mode within ``GEOMETRIC_STD`` (or where ``start`` already is): its
    direction, and with it the measures held fixed, is kept; only less of the width
    change is made.
    """
    var = variances[: J.shape[1]]
    step = _min_norm_step(J, var, d)
    lim = np.maximum(GEOMETRIC_STD * np.sqrt(var), np.abs(start))
    end = np.abs(start + step)
    if np.all(end <= lim):
        return step
    # Largest alpha with |start + alpha step| <= lim in every mode (start is inside).
    with np.errstate(divide="ignore", invalid="ignore"):
        room = np.where(step > 0, (lim - start) / step, np.where(step < 0, (-lim - start) / step, np.inf))
    return step * float(np.clip(np.min(room), 0.0, 1.0))


#: The measures of the mouth in the lower-face model's frame: the width (48-54), the three
#: inner-lip openings, the chin's offset from the shared points' centroid (the join), and
#: the jaw's width at the mouth's level (4-12).
_LOWER_ROWS = (((54,), (48,)), ((61,), (67,)), ((62,), (66,)), ((63,), (65,)),
               ((8,), tuple(IBUG68.shared)), ((12,), (4,)))
_EYE_ROWS = (((45,), (36,)),)


def width_holding_cost(target: AAM) -> float:
    """How much dearer the geometric width step is than a free change of the width.

    At the target's mean lower face: the Mahalanobis norm (mode standard deviations) of
    the least-norm step that changes the mouth width by one unit while holding the lip
    opening, the chin and the jaw width (:class:`_MouthGeometry`), over that of the step
    that changes the width alone. 1: the model widens the mouth without moving the rest;
    large: it can do so only by moving every mode far (a lower face of four modes held by
    four measures, wild d12: 20; the demo's s23: 1.9; wild d18, two modes: 1.2).
    """
    k = target.lower.n_modes
    d = _Differences(target.lower, target.lower_index, _LOWER_ROWS)
    _, J = d.measures(np.zeros(k), _MouthGeometry._combine)
    var = np.asarray(target.lower.eigenvalues, dtype=np.float64)
    e1 = np.zeros(J.shape[0])
    e1[0] = 1.0
    step = _min_norm_step(J, var, e1)
    moved = float((J @ step)[0])
    free = 1.0 / math.sqrt(max(float(J[0] @ (var * J[0])), 1e-300))
    if moved <= 1e-12:
        return float("inf")
    return float(np.linalg.norm(step / np.sqrt(var)) / moved / free)


class _MouthGeometry:
    """The source's mouth-width deviation carried onto the target's lower-face parameters.

    In each model's own frame (the placed lower face is ``rbar * s_upper`` times the
    lower instance, the eye corners ``s_upper`` times the upper one), the normalised
    width of a frame is ``w(l) * ratio / e(u)``: ``w`` the 48-54 distance of the lower
    instance, ``e`` the 36-45 distance of the upper instance, ``ratio`` the lower/upper
    scale ratio (the source frame's own ``f * rbar_1``; the target's ``rbar_2``, which
    :meth:`Transfer.assemble` uses).  The wanted target width is the target's width at
    its mean shapes plus the source's deviation from its width at its mean shapes.  The
    correction of ``l2`` is the one of least Mahalanobis norm (mode variances) that makes
    the linearised width the wanted one while the inner-lip opening (61-67, 62-66,
    63-65), the height of the chin (8) below the shared points and the jaw's width at
    the mouth's level (4-12) stay as mapped: one Gauss-Newton step of four linear
    constraints (the measures are distances of points linear in ``l``, so the step is
    exact to second order).  The jaw: the modes that widen the mouth also widen the
    face outline, which the pairs carry well; kept, the correction moves the mouth
    corners and not the cheeks (an independent landmarker's chin follows the outline:
    docs/TRANSFER.md).
    """

    def __init__(self, source: AAM, target: AAM, source_ratio: float, target_ratio: float):
        self.src_ratio, self.tgt_ratio = float(source_ratio), float(target_ratio)
        self._src_lower = _Differences(source.lower, source.lower_index, _LOWER_ROWS[:1])
        self._src_eyes = _Differences(source.upper, source.upper_index, _EYE_ROWS)
        self._tgt_lower = _Differences(target.lower, target.lower_index, _LOWER_ROWS)
        self._tgt_eyes = _Differences(target.upper, target.upper_index, _EYE_ROWS)
        self._var = np.asarray(target.lower.eigenvalues, dtype=np.float64)
        self.source_mean = self._source_width(np.zeros(source.upper.n_modes), np.zeros(source.lower.n_modes), 1.0)
        self.target_mean = self._target_width(np.zeros(target.upper.n_modes), np.zeros(target.lower.n_modes))

    @staticmethod
    def _norm(d) -> float:
        return math.hypot(d[0, 0], d[0, 1])

    def _source_width(self, u1, l1, f):
        return self._norm(self._src_lower(l1)) * f * self.src_ratio / self._norm(self._src_eyes(u1))

    def _target_width(self, u2, l2):
        return self._norm(self._tgt_lower(l2)) * self.tgt_ratio / self._norm(self._tgt_eyes(u2))

    def wanted(self, u1, l1, f) -> float:
        """The result's normalised mouth width for a source frame."""
        return self.target_mean + self._source_width(u1, l1, f) - self.source_mean

    #: Measures from the six distances: width, mean of the three lip openings, chin, jaw.
    _combine = np.array([[1, 0, 0, 0], [0, 1 / 3, 0, 0], [0, 1 / 3, 0, 0], [0, 1 / 3, 0, 0],
                         [0, 0, 1, 0], [0, 0, 0, 1]], dtype=np.float64)

    def corrected(self, u1, l1, f, u2, l2) -> np.ndarray:
        """``l2`` moved so that the result's mouth width is :meth:`wanted`."""
        l2 = np.asarray(l2, dtype=np.float64)
        want = self.wanted(u1, l1, f) * self._norm(self._tgt_eyes(u2)) / self.tgt_ratio
        vals, J = self._tgt_lower.measures(l2, self._combine)
        d = np.zeros(len(vals))
        d[0] = want - vals[0]
        return l2 + _least_norm_step(J, self._var, d, l2)


#: The measures of the eyes in the upper-face model's frame: the four lid distances, the
#: outer eye corners (36-45), and each brow middle's offset from its eye's centre.
_UPPER_ROWS = (((37,), (41,)), ((38,), (40,)), ((43,), (47,)), ((44,), (46,)), ((45,), (36,)),
               ((19,), tuple(range(36, 42))), ((24,), tuple(range(42, 48))))


class _EyeGeometry:
    """The source's relative eye openings carried onto the target's upper-face parameters.

    The normalised opening of an eye is the mean of its two lid distances over the
    outer eye-corner distance, both of the upper instance (one model frame: no scale
    ratio is needed).  Each eye's wanted result is the target's opening at its mean shape
    times the source frame's over the source's at its mean shape (a blink that halves the
    source's opening halves the target's: relative closure is what a viewer compares
    between two faces whose eyes differ in size).  The eyes are measured apart, so a wink
    stays a wink where the target's model can close one eye alone (one measure of both
    eyes made a wink a squint of both, wild d3 onto d18).  The correction of ``u2`` is the
    one of least Mahalanobis norm (mode variances) that sets the two linearised openings
    while both brow heights and the eye corners stay as mapped: one Gauss-Newton step of
    five linear constraints, as :class:`_MouthGeometry` (a model whose modes move the eyes
    together gets the best compromise, :func:`_min_norm_step`).
    """

    #: The source's relative opening is clipped to this range (a fit that tears the
    #: eyes open must not open the target's wider than this).
    RELATIVE = (0.0, 1.6)
    #: Measures from the seven distances: the two eyes' openings (the mean of two lid
    #: distances each), the corners, the two brows.
    _combine = np.array([[0.5, 0, 0, 0, 0], [0.5, 0, 0, 0, 0], [0, 0.5, 0, 0, 0], [0, 0.5, 0, 0, 0],
                         [0, 0, 1, 0, 0], [0, 0, 0, 1, 0], [0, 0, 0, 0, 1]], dtype=np.float64)

    def __init__(self, source: AAM, target: AAM):
        self._src = _Differences(source.upper, source.upper_index, _UPPER_ROWS[:5])
        self._tgt = _Differences(target.upper, target.upper_index, _UPPER_ROWS)
        self._var = np.asarray(target.upper.eigenvalues, dtype=np.float64)
        self.source_mean = self._source_openings(np.zeros(source.upper.n_modes))
        vals, _ = self._tgt.measures(np.zeros(target.upper.n_modes), self._combine)
        self.target_mean = vals[:2] / vals[2]

    def _source_openings(self, u1) -> np.ndarray:
        d = self._src(u1)
        n = np.hypot(d[:, 0], d[:, 1])
        return np.array([n[0:2].mean(), n[2:4].mean()]) / max(n[4], 1e-12)

    def wanted(self, u1) -> np.ndarray:
        """The result's two normalised eye openings (iBUG 36-41, 42-47) for a source frame."""
        rel = self._source_openings(u1) / np.maximum(self.source_mean, 1e-12)
        return self.target_mean * np.clip(rel, *self.RELATIVE)

    def corrected(self, u1, u2) -> np.ndarray:
        """``u2`` moved so that the result's eye openings are :meth:`wanted`."""
        u2 = np.asarray(u2, dtype=np.float64)
        vals, J = self._tgt.measures(u2, self._combine)
        d = np.zeros(len(vals))
        d[:2] = self.wanted(u1) * vals[2] - vals[:2]
        return u2 + _least_norm_step(J, self._var, d, u2)


# --------------------------------------------------------------------------- streaming
class FrameProjector:
    """``AAM.project_frame`` with the texture projection in float32, for streaming a clip.

    Same parameters as :meth:`aamcore.model.aam.AAM.project_frame` (texture parameters to
    ~1e-4 of a grey level), at a fraction of its cost per frame.
    """

    def __init__(self, aam: AAM):
        self.aam = aam
        self._mean = aam.texture.mean.astype(np.float32)
        self._basis = np.ascontiguousarray(aam.texture.components, dtype=np.float32)

    def __call__(self, image: np.ndarray, points) -> FrameParams:
        aam = self.aam
        points = np.asarray(points, dtype=np.float64)
        if points.shape != (IBUG68.n_points, 2) or not np.isfinite(points).all():
            raise TransferError(f"source landmarks must be a finite (68, 2) array, got {points.shape}")
        p, sf = aam.full.project(points)
        u, su = aam.upper.project(points[aam.upper_index])
        lo, sl = aam.lower.project(points[aam.lower_index])
        tex = aam.reference.warp_to_reference(image, points).reshape(-1)
        t = (self._basis @ (tex - self._mean)).astype(np.float64)
        return FrameParams(u=u, l=lo, t=t, p=p, sim_full=sf, sim_upper=su, sim_lower=sl)


def project_frames(aam: AAM, frames, points):
    """Yield each frame's :class:`FrameParams` for paired iterables of frames and landmarks.

    A frame without landmarks (NaN: lost by the tracker) yields None, which
    :func:`transfer_frames` fills in.
    """
    project = FrameProjector(aam)
    for image, pts in zip(frames, points, strict=False):  # two streams: the shorter ends it
        pts = np.asarray(pts, dtype=np.float64)
        yield project(image, pts) if np.isfinite(pts).all() else None


def _valid(params) -> bool:
    return params is not None and all(
        np.isfinite(np.asarray(getattr(params, k), dtype=np.float64)).all()
        for k in ("u", "l", "t", "sim_upper", "sim_lower"))


def _neutral(transfer: Transfer) -> FrameParams:
    """Source parameters of the mean face at a unit lower-face factor."""
    src = transfer.source
    return FrameParams(u=np.zeros(src.upper.n_modes), l=np.zeros(src.lower.n_modes),
                       t=np.zeros(src.texture.n_modes), p=np.zeros(src.full.n_modes),
                       sim_full=np.array([1.0, 0, 0, 0]), sim_upper=np.array([1.0, 0, 0, 0]),
                       sim_lower=np.array([transfer.source_ratio, 0, 0, 0]))


def bridge_gaps(points) -> np.ndarray:
    """A scene's landmarks with each run of lost frames between two good ones interpolated.

    A lost scene frame used to keep the last good frame's landmarks, so on a moving head
    the synthesised face sat where the head had been (a doubled mouth and jaw). Straight
    lines between the good frames on either side are nearer: NME of the guess against the
    reference landmarks on the wild clips' lost frames, held / interpolated, d0 0.038 /
    0.024, d18 0.036 / 0.018, d12 (a shaken camera) 0.44 / 0.18.  Lost frames before the
    first good one or after the last stay NaN (passed through, or held, as before).

    Parameters
    ----------
    points : array_like, shape (N, n, 2)
        Landmarks of every frame, NaN on the lost ones.

    Returns
    -------
    ndarray, shape (N, n, 2)
        A copy with the interior gaps filled.
    """
    pts = np.array(points, dtype=np.float64)
    if pts.ndim != 3 or len(pts) == 0:
        return pts
    good = np.isfinite(pts).all(axis=(1, 2))
    idx = np.flatnonzero(good)
    at = np.flatnonzero(~good)
    if len(idx):
        at = at[(at > idx[0]) & (at < idx[-1])]  # only runs with a good frame on both sides
    if len(idx) < 2 or not len(at):
        return pts
    # Per frame to fill: its good neighbours before and after, and the weight between them.
    k = np.searchsorted(idx, at)
    before, after = idx[k - 1], idx[k]
    w = ((at - before) / (after - before))[:, None, None]
    pts[at] = (1 - w) * pts[before] + w * pts[after]
    return pts


def hold_last(items):
    """Yield the items, then the last one forever (a target clip shorter than the source)."""
    last = None
    got = False
    for last in items:
        got = True
        yield last
    if not got:
        raise TransferError("the target scene has no frames")
    yield from itertools.repeat(last)


def transfer_frames(transfer: Transfer, source_params, scene, *, hold: bool = True):
    """Transfer a stream of source frames onto a target scene, one frame at a time.

    Nothing is kept between frames, so a clip of any length runs in constant memory.

    Parameters
    ----------
    transfer : Transfer
    source_params : iterable of FrameParams (or None)
        One per source frame; its length sets the output's.  None or NaN parameters (a
        lost frame) repeat the last good frame's (the mean face before any).
    scene : iterable of (image, points), or one (image, points) tuple
        The target scene: a clip's frames with their landmarks (held on the last when
        shorter than the source if ``hold``), or a single still.  A scene frame with NaN
        landmarks keeps the last good head pose; before any, it passes through unchanged.

    Yields
    ------
    TransferResult
    """
    if isinstance(scene, tuple) and len(scene) == 2 and isinstance(scene[0], np.ndarray) and scene[0].ndim == 3:
        scene_iter = itertools.repeat(scene)
        still = True
    else:
        scene_iter = hold_last(scene) if hold else iter(scene)
        still = False
    # A still's similarity is the same every frame: project it once.
    sim = transfer.scene_similarity(scene[1]) if still else None
    sim_pts = np.asarray(scene[1], dtype=np.float64) if still else None
    last_params = None
    # The source sets the length: a held scene never ends, and with hold=False a
    # shorter scene ends the output early.
    for params, (image, pts) in zip(source_params, scene_iter, strict=False):
        # One lost frame must not stop a video: a source frame without parameters repeats
        # the last good one (the mean face before any), a scene frame without landmarks
        # keeps the last good pose (and passes through untouched before any).
        if _valid(params):
            last_params = params
        else:
            params = last_params if last_params is not None else _neutral(transfer)
        if not still:
            pts = np.asarray(pts, dtype=np.float64)
            if np.isfinite(pts).all():
                sim = transfer.scene_similarity(pts)
                sim_pts = pts
            elif sim is None:
                image = np.asarray(image)
                yield TransferResult(image=image.copy(), points=np.full((IBUG68.n_points, 2), np.nan),
                                     mask=np.zeros(image.shape[:2], np.float32),
                                     upper=np.full((len(transfer._up_index), 2), np.nan),
                                     lower=np.full((len(transfer._lo_index), 2), np.nan),
                                     join_residual=float("nan"), lower_factor=float("nan"))
                continue
        # A scene frame without landmarks keeps the last pose, and is not warped.
        warp_pts = sim_pts if still or np.isfinite(pts).all() else None
        yield transfer.frame(params, image, warp_pts, scene_sim_upper=sim)
