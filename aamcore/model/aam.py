"""The person-specific Active Appearance Model: building, projecting, saving and loading.

An :class:`AAM` holds (METHOD §2):

- three shape models (full face for fitting, upper and lower face for transfer), each
  with its own global similarity;
- one colour (RGB) texture model over the reference frame of the full mean shape;
- the multi-scale fitting data: per pyramid level, the reference frame at that scale and
  a *grey* appearance model (its own PCA of grey textures, 95 % of the variance).  The
  fitters use grey raw pixels because the cost of an iteration grows with the number of
  channels and the colour model adds little to the alignment (menpofit's setting too).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from aamcore.errors import AamError, ModelError
from aamcore.io.atomic import atomic_save_npz
from aamcore.io.npz import NpzFormatError, read_npz
from aamcore.markup import IBUG68
from aamcore.model.shape import ShapeModel, build_shape_model, check_shapes
from aamcore.model.texture import TextureModel, build_texture_model
from aamcore.model.warp import ReferenceFrame
from aamcore.progress import report
from aamcore.threads import single_threaded_blas

#: Version of the saved model format; files of a newer version are refused.
FORMAT_VERSION = 1
_FORMAT_NAME = "aamcore-aam"
MIN_FRAMES = 5


# --------------------------------------------------------------------------- images
def to_grey(image: np.ndarray) -> np.ndarray:
    """RGB uint8 (or grey) image -> grey float32 (0-255)."""
    if image.ndim == 3:
        # A crop (a view with the frame's row stride) goes to OpenCV as it is: copying it
        # contiguous first cost 0.8 ms a 4K face crop, for the same grey image.
        image = cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)
    return image.astype(np.float32)


def pyramid_level(grey: np.ndarray, scale: float):
    """Grey image at pyramid ``scale`` and the per-axis factors ``(sx, sy)``.

    ``cv2.resize`` with ``INTER_AREA`` averages the source pixels (anti-aliasing); a point
    ``x`` maps to ``(x + 0.5) * sx - 0.5`` (pixel centres at integers).
    """
    if scale == 1:
        return grey, (1.0, 1.0)
    h, w = grey.shape[:2]
    W, H = max(int(round(w * scale)), 1), max(int(round(h * scale)), 1)
    return cv2.resize(grey, (W, H), interpolation=cv2.INTER_AREA), (W / w, H / h)


#: Below this ratio of the model's face size to the frame's, the frame is fitted (and a
#: training frame sampled) on a copy scaled so that the face matches the model: sampling
#: a 250 px face on a reference frame made for ~100 px faces skips pixels (aliasing).
FACE_MATCH_BELOW = 0.8


def rms_radius(points: np.ndarray) -> float:
    """RMS distance of the points to their centroid (a face's size)."""
    c = points - points.mean(0)
    return float(np.sqrt((c**2).sum(1).mean()))


def face_level(image: np.ndarray, points: np.ndarray, scale: float, model_radius: float,
               margin: float = 2.2):
    """The image a pyramid level fits on: a crop around ``points``, scaled to the model.

    Parameters
    ----------
    image : (H, W) float32 grey or (H, W, 3) uint8 RGB ndarray
    points : (n, 2) ndarray
        Current (or annotated) shape in frame pixels.
    scale : float
        The level's pyramid scale (0.5, 1).
    model_radius : float
        RMS radius of the model's full-resolution reference shape.
    margin : float
        Crop half-size beyond the shape's box, in shape RMS radii (the fit's position
        bound is smaller, so the face never leaves the crop).

    Returns
    -------
    img : float32 grey ndarray
        The crop at the level's resolution.
    origin : (2,) ndarray
        Top-left corner of the crop in frame pixels.
    factors : (2,) ndarray
        Level pixels per frame pixel (x, y).

    A face of about the model's size (ratio >= :data:`FACE_MATCH_BELOW`) keeps the
    plain pyramid factor; a larger one is scaled down to the model's size first
    (``INTER_AREA`` averages the skipped pixels).  Faces are never scaled up.
    """
    r = rms_radius(points)
    k = model_radius / r if r > 0 else 1.0
    f = scale * (k if k < FACE_MATCH_BELOW else 1.0)
    h, w = image.shape[:2]
    lo = points.min(0) - margin * r
    hi = points.max(0) + margin * r
    x0 = int(np.clip(np.floor(lo[0] / 2) * 2, 0, max(w - 2, 0)))
    y0 = int(np.clip(np.floor(lo[1] / 2) * 2, 0, max(h - 2, 0)))
    x1 = int(np.clip(np.ceil(hi[0]) + 1, x0 + 2, w))
    y1 = int(np.clip(np.ceil(hi[1]) + 1, y0 + 2, h))
    crop = image[y0:y1, x0:x1]
    grey = to_grey(crop) if crop.ndim == 3 or crop.dtype != np.float32 else crop
    if f == 1:
        return grey, np.array([x0, y0], float), np.array([1.0, 1.0])
    cw, ch = x1 - x0, y1 - y0
    W, H = max(int(round(cw * f)), 1), max(int(round(ch * f)), 1)
    img = cv2.resize(grey, (W, H), interpolation=cv2.INTER_AREA if f < 1 else cv2.INTER_LINEAR)
    return img, np.array([x0, y0], float), np.array([W / cw, H / ch])


def points_to_level(points: np.ndarray, factors) -> np.ndarray:
    """Frame coordinates -> pyramid-level coordinates."""
    return (points + 0.5) * np.asarray(factors) - 0.5


def points_from_level(points: np.ndarray, factors) -> np.ndarray:
    """Pyramid-level coordinates -> frame coordinates."""
    return (points + 0.5) / np.asarray(factors) - 0.5


#: Features the fitters can run on (``build_aam(fit_features=)``): ``"grey"`` raw grey
#: pixels, ``"igo"`` image gradient orientations (Tzimiropoulos et al. 2012): per pixel
#: the gradient divided by its (softened) magnitude, two channels.
FIT_FEATURES = ("grey", "igo")
#: Softening of the IGO normalisation (grey levels per pixel): a gradient much weaker than
#: this (a flat cheek, sensor noise) tends to 0 instead of a random unit vector.
IGO_EPS = 2.0
#: Scale of the IGO channels, so that residuals are of the order of grey levels.
IGO_SCALE = 100.0


def level_features(grey: np.ndarray, kind: str = "grey") -> np.ndarray:
    """A level's grey image (float32) -> the image the fitter samples.

    ``"grey"``: itself (H, W).  ``"igo"``: (H, W, 2) float32, ``IGO_SCALE * g / sqrt(|g|^2 +
    IGO_EPS^2)`` with ``g`` the central-difference gradient: invariant to gain and bias of
    the lighting, a glasses' glare or a low-texture chin only change where it is weak.
    """
    if kind == "grey":
        return grey
    if kind != "igo":
        raise ModelError(f"unknown fitting features {kind!r}; use one of {', '.join(FIT_FEATURES)}")
    gx = cv2.Sobel(grey, cv2.CV_32F, 1, 0, ksize=3, scale=0.125, borderType=cv2.BORDER_REPLICATE)
    gy = cv2.Sobel(grey, cv2.CV_32F, 0, 1, ksize=3, scale=0.125, borderType=cv2.BORDER_REPLICATE)
    k = IGO_SCALE / np.sqrt(gx * gx + gy * gy + np.float32(IGO_EPS ** 2))
    return cv2.merge([gx * k, gy * k])


def texture_vector(t: np.ndarray) -> np.ndarray:
    """A sampled (N,) or (N, C) feature texture -> one vector, channel-major (C*N,)."""
    return t if t.ndim == 1 else np.ascontiguousarray(t.T).reshape(-1)


# --------------------------------------------------------------------------- model
@dataclass
class FittingLevel:
    """Fitting data of one pyramid level.

    Attributes
    ----------
    scale : float
        Image scale of the level (0.5 = half resolution).
    reference : ReferenceFrame
        The reference frame at this scale.
    appearance : TextureModel
        Grey appearance model (raw pixels, PCA 95 %) over ``reference``.
    residuals : (M,) ndarray
        RMS grey residual of each training frame's texture after projection on
        ``appearance`` (a floor for the residual of a good fit).
    """

    scale: float
    reference: ReferenceFrame
    appearance: TextureModel
    residuals: np.ndarray
    #: RMS residual of each training texture under a model built *without* it
    #: (leave-one-out): what a good fit of an unseen frame leaves, the reference of a
    #: fit's quality score.  None for models saved before it existed.
    loo_residuals: np.ndarray | None = None

    @property
    def unseen_residual(self) -> float:
        """Typical residual of a good fit of a frame the model was not built from."""
        if self.loo_residuals is not None and len(self.loo_residuals):
            return float(np.median(self.loo_residuals))
        return 2.5 * float(np.median(self.residuals))


@dataclass
class FrameParams:
    """A frame's parameters (METHOD §2): u, l, t, the full-face p, and each subset's similarity."""

    u: np.ndarray
    l: np.ndarray  # noqa: E741 - the paper's name
    t: np.ndarray
    p: np.ndarray
    sim_full: np.ndarray
    sim_upper: np.ndarray
    sim_lower: np.ndarray


@dataclass
class AAM:
    """A subject's Active Appearance Model.

    Attributes
    ----------
    full, upper, lower : ShapeModel
        Shape models of all 68 points, of ``IBUG68.upper`` (37) and ``IBUG68.lower`` (34).
    texture : TextureModel
        Colour (RGB) texture model over ``reference``.
    reference : ReferenceFrame
        Full-resolution reference frame (the full mean shape at ~``reference_pixels`` pixels).
    levels : list of FittingLevel
        Multi-scale fitting data, coarse to fine.
    box_calibration : (4,) ndarray
        Face-box-to-shape mapping (see :func:`aamcore.model.detect.place_shape`).
    n_train : int
        Number of annotated frames the model was built from.
    lower_ratio_mean : float or None
        Mean lower/upper scale ratio ``s_lower / s_upper`` of the training shapes (the
        ``rbar`` of the transfer's lower-face scale, docs/TRANSFER.md), computed when the
        model is built; None for model files written before it was kept (the transfer
        then computes it from the subject's annotations).
    """

    full: ShapeModel
    upper: ShapeModel
    lower: ShapeModel
    texture: TextureModel
    reference: ReferenceFrame
    levels: list
    box_calibration: np.ndarray
    n_train: int
    upper_index: np.ndarray = field(default_factory=lambda: IBUG68.upper.copy())
    lower_index: np.ndarray = field(default_factory=lambda: IBUG68.lower.copy())
    #: What the fitting levels' appearance models are built on (:data:`FIT_FEATURES`).
    fit_features: str = "grey"
    lower_ratio_mean: float | None = None

    @property
    def n_modes(self) -> dict:
        """Number of modes of each model: ``{"full", "upper", "lower", "texture"}``."""
        return {"full": self.full.n_modes, "upper": self.upper.n_modes,
                "lower": self.lower.n_modes, "texture": self.texture.n_modes}

    # ------------------------------------------------------------------ use
    def instance(self, p=None, similarity=None, t=None):
        """Shape and colour texture of parameters.

        Parameters
        ----------
        p : (k,) array, optional
            Full-face shape parameters (mean if omitted).
        similarity : (4,) array, optional
            ``(scale, rotation, tx, ty)`` placing the shape.
        t : (m,) array, optional
            Texture parameters (mean texture if omitted).

        Returns
        -------
        points : (68, 2) ndarray
        texture : (N, 3) ndarray
            Colour texture in the reference frame's mask order (0-255, not clipped);
            ``reference.texture_to_image`` turns it into an image.
        """
        return self.full.instance(p, similarity), self.texture.instance(t)

    def project_frame(self, image: np.ndarray, points: np.ndarray) -> FrameParams:
        """Parameters of one frame: its landmarks projected subset by subset, and its texture.

        Parameters
        ----------
        image : (H, W, 3) uint8 RGB ndarray
        points : (68, 2) ndarray
        """
        with single_threaded_blas():
            return self._project_frame(image, points)

    def _project_frame(self, image, points) -> FrameParams:
        points = np.asarray(points, dtype=np.float64)
        p, sf = self.full.project(points)
        u, su = self.upper.project(points[self.upper_index])
        lo, sl = self.lower.project(points[self.lower_index])
        t = self.texture.project(self.reference.warp_to_reference(image, points))
        return FrameParams(u=u, l=lo, t=t, p=p, sim_full=sf, sim_upper=su, sim_lower=sl)

    # ------------------------------------------------------------------ files
    def to_arrays(self) -> dict:
        a = {"format": np.array(_FORMAT_NAME), "format_version": np.array(FORMAT_VERSION),
             "n_train": np.array(self.n_train), "box_calibration": self.box_calibration,
             "upper_index": self.upper_index, "lower_index": self.lower_index,
             "reference_shape": self.reference.shape, "triangles": self.reference.triangles,
             "level_scales": np.array([lv.scale for lv in self.levels], dtype=np.float64),
             "fit_features": np.array(self.fit_features)}
        if self.lower_ratio_mean is not None:
            # An optional member: readers of format 1 that predate it ignore it.
            a["lower_ratio_mean"] = np.array(float(self.lower_ratio_mean))
        a.update(self.full.to_arrays("full_"))
        a.update(self.upper.to_arrays("upper_"))
        a.update(self.lower.to_arrays("lower_"))
        a.update(self.texture.to_arrays("texture_"))
        # Warp tables: loading then skips locating every reference pixel (0.57 s of every
        # `aamcore transfer` on the demo went into rebuilding them for the two models).
        a.update(self.reference.tables("reference_"))
        for i, lv in enumerate(self.levels):
            a.update(lv.reference.tables(f"level{i}_reference_"))
            a.update(lv.appearance.to_arrays(f"level{i}_"))
            a[f"level{i}_residuals"] = lv.residuals
            if lv.loo_residuals is not None:
                a[f"level{i}_loo_residuals"] = lv.loo_residuals
            a[f"level{i}_reference_shape"] = lv.reference.shape
        return a

    def save(self, path) -> Path:
        """Save as a versioned ``.npz`` (atomic write), members stored, not deflated.

        Most of a model is the texture basis (float64 noise to zlib: 5.0 MB deflated of
        5.4 MB on the demo), and inflating it cost ~0.05 s CPU per model on every load,
        i.e. on every ``aamcore transfer``; stored, the file is ~12 % larger and loads in
        ~0.007 s.  Deflated files (written before) load the same way.
        """
        return atomic_save_npz(path, compress=False, **self.to_arrays())

    @classmethod
    def load(cls, path) -> AAM:
        """Load a model saved by :meth:`save`.

        Raises
        ------
        ModelError
            When the file is missing, corrupt, not an aamcore model, or of a newer version.
        """
        path = Path(path)
        if not path.is_file():
            raise ModelError(f"{path}: model file not found")
        try:  # the safe reader: no pickle, declared sizes checked before anything is allocated
            a = read_npz(path)
        except NpzFormatError as e:
            raise ModelError(f"{e.path}: not a readable model file ({e.reason})") from None
        for name, arr in a.items():
            # NaN in a model spreads silently into every fit and transfer made with it.
            if arr.dtype.kind == "f" and arr.size and not np.isfinite(arr).all():
                raise ModelError(f"{path}: damaged model file (member {name!r} holds NaN or infinity)")
        if str(a.get("format", "")) != _FORMAT_NAME or "format_version" not in a:
            raise ModelError(f"{path}: not an aamcore AAM file")
        v = int(a["format_version"])
        if v > FORMAT_VERSION:
            raise ModelError(f"{path}: model format version {v} is newer than this aamcore "
                             f"(reads up to {FORMAT_VERSION}); upgrade aamcore")
        try:
            return cls._from_arrays(a)
        except AamError:
            raise
        except Exception as e:  # a damaged or hand-edited file: name it, one line
            raise ModelError(f"{path}: damaged model file ({type(e).__name__}: {e})") from None

    @classmethod
    def _from_arrays(cls, a) -> AAM:
        tris = np.asarray(a["triangles"], dtype=np.int64)

        def frame(prefix):
            # Saved tables when the file has them (files written before them: rebuilt).
            if f"{prefix}pixel_triangle" in a:
                return ReferenceFrame.from_tables(a[f"{prefix}shape"], tris, a[f"{prefix}mask"],
                                                  a[f"{prefix}pixel_triangle"], a[f"{prefix}barycentric"],
                                                  a.get(f"{prefix}nearest"))
            return ReferenceFrame.from_shape(a[f"{prefix}shape"], tris)

        reference = frame("reference_")
        levels = []
        features = str(a["fit_features"]) if "fit_features" in a else "grey"
        if features not in FIT_FEATURES:
            raise ModelError(f"unknown fitting features {features!r}")
        for i, s in enumerate(np.asarray(a["level_scales"], dtype=np.float64)):
            ref = frame(f"level{i}_reference_")
            app = TextureModel.from_arrays(a, f"level{i}_")
            channels = 2 if features == "igo" else 1
            if app.components.shape[1] != channels * ref.n_pixels or len(app.mean) != channels * ref.n_pixels:
                raise ModelError("fitting level does not match its reference frame")
            loo = a.get(f"level{i}_loo_residuals")
            levels.append(FittingLevel(float(s), ref, app, np.asarray(a[f"level{i}_residuals"]),
                                       None if loo is None else np.asarray(loo)))
        texture = TextureModel.from_arrays(a, "texture_")
        if texture.n_pixels != reference.n_pixels:
            raise ModelError("texture model does not match the reference frame")
        return cls(full=ShapeModel.from_arrays(a, "full_"), upper=ShapeModel.from_arrays(a, "upper_"),
                   lower=ShapeModel.from_arrays(a, "lower_"), texture=texture, reference=reference,
                   levels=levels, box_calibration=np.asarray(a["box_calibration"], dtype=np.float64),
                   n_train=int(a["n_train"]), upper_index=np.asarray(a["upper_index"], dtype=np.int64),
                   lower_index=np.asarray(a["lower_index"], dtype=np.int64), fit_features=features,
                   lower_ratio_mean=float(a["lower_ratio_mean"]) if "lower_ratio_mean" in a else None)


# --------------------------------------------------------------------------- build
def _check_inputs(images, shapes):
    n = len(images)
    if n != len(shapes):
        raise ModelError(f"{n} images but {len(shapes)} shapes")
    if n < MIN_FRAMES:
        raise ModelError(f"too few annotated frames to build a model: {n} (need at least {MIN_FRAMES})")
    shapes = np.asarray(shapes, dtype=np.float64)
    if shapes.ndim != 3 or shapes.shape[1:] != (IBUG68.n_points, 2):
        raise ModelError(f"shapes must be (N, {IBUG68.n_points}, 2), got {shapes.shape}")
    shapes = check_shapes(shapes, "annotated frame")
    for i, im in enumerate(images):
        if not (isinstance(im, np.ndarray) and im.ndim == 3 and im.shape[2] == 3 and im.dtype == np.uint8):
            raise ModelError(f"image {i} must be an (H, W, 3) uint8 RGB array")
    return shapes


#: Variance kept by the full-face (fitting) shape model when ``shape_variance`` keeps
#: fewer than :data:`FIT_MIN_MODES` modes.  The upper and lower models (transfer) keep
#: METHOD's ``shape_variance``.  95 % is too little for fitting from a few similar
#: annotations: in a clip with any head motion the pose dominates the variance and 95 %
#: kept 2-4 modes on the wild clips (d0: 2, d18: 3), which cannot represent the
#: expressions (projecting the annotations alone left NME 0.009-0.013).
FIT_SHAPE_VARIANCE = 0.99
FIT_MIN_MODES = 15


def build_aam(images, shapes, *, shape_variance: float = 0.95, texture_variance: float = 0.95,
              n_scales: int = 2, reference_pixels: int = 9000, progress=None,
              fit_shape_variance: float | None = FIT_SHAPE_VARIANCE, fit_features: str = "grey") -> AAM:
    """Build a subject's AAM from annotated frames.

    Parameters
    ----------
    images : sequence of (H, W, 3) uint8 RGB ndarray
        The annotated frames.
    shapes : (N, 68, 2) array
        Their landmarks.
    shape_variance, texture_variance : float
        Fraction of variance kept by the shape and texture PCAs (the grey fitting
        models use ``texture_variance`` too).
    fit_shape_variance : float or None
        Variance the full-face shape model (the fitters') keeps when ``shape_variance``
        gives it fewer than ``FIT_MIN_MODES`` modes (at most that many); None: never.
    fit_features : {"grey", "igo"}
        What the fitters' appearance models are built on (:func:`level_features`).
    n_scales : int
        Pyramid levels for fitting; scales are ``0.5 ** (n_scales - 1 - i)`` (2: half, full).
    reference_pixels : int
        About how many pixels the full-resolution reference mask holds.
    progress : callable, optional
        ``progress(done, total)``, once per frame and per stage.

    Returns
    -------
    AAM

    Raises
    ------
    ModelError
        Fewer than 5 frames, or a degenerate shape (NaN, all points equal, collinear).
    """
    with single_threaded_blas():
        return _build_aam(images, shapes, shape_variance, texture_variance, n_scales,
                          reference_pixels, progress, fit_shape_variance, fit_features)


def _build_aam(images, shapes, shape_variance, texture_variance, n_scales, reference_pixels, progress,
               fit_shape_variance=None, fit_features="grey"):
    if fit_features not in FIT_FEATURES:
        raise ModelError(f"unknown fitting features {fit_features!r}; use one of {', '.join(FIT_FEATURES)}")
    shapes = _check_inputs(images, shapes)
    if n_scales < 1:
        raise ModelError(f"n_scales must be at least 1, got {n_scales}")
    if not reference_pixels >= 400 * 4 ** (n_scales - 1):
        raise ModelError(f"reference_pixels must be at least {400 * 4 ** (n_scales - 1)} for "
                         f"{n_scales} scales (400 at the coarsest), got {reference_pixels}")
    M = len(images)
    total = M + 2
    full = build_shape_model(shapes, shape_variance)
    if fit_shape_variance and full.n_modes < FIT_MIN_MODES:
        full = build_shape_model(shapes, max(fit_shape_variance, shape_variance), max_modes=FIT_MIN_MODES)
    upper = build_shape_model(shapes[:, IBUG68.upper], shape_variance)
    lower = build_shape_model(shapes[:, IBUG68.lower], shape_variance)
    size2 = (full.mean**2).sum()
    for name, sm in (("full", full), ("upper", upper), ("lower", lower)):
        # Variance at round-off level: the shapes differ by a similarity at most.
        if sm.n_modes == 0 or sm.eigenvalues.sum() <= 1e-12 * size2:
            raise ModelError(f"the annotated {name}-face shapes do not vary beyond position, size and "
                             "rotation: annotate frames with different expressions")
    reference = ReferenceFrame.from_mean(full.mean, reference_pixels)
    scales = [0.5 ** (n_scales - 1 - i) for i in range(n_scales)]
    refs = [reference if s == 1 else reference.scaled(s) for s in scales]

    colour = np.empty((M, reference.n_pixels, 3), dtype=np.float32)
    ch = 2 if fit_features == "igo" else 1
    grey = [np.empty((M, ch * r.n_pixels), dtype=np.float32) for r in refs]
    model_radius = rms_radius(reference.shape)
    for i, (im, sh) in enumerate(zip(images, shapes, strict=True)):
        colour[i] = reference.warp_to_reference(im, sh)
        for j, (s, r) in enumerate(zip(scales, refs, strict=True)):
            # The same crop and scale the fitter uses (fitting.Fitter._fit), so that the
            # grey model is built from textures sampled as a fit samples them.
            gl, o, f = face_level(im, sh, s, model_radius)
            grey[j][i] = texture_vector(r.warp_to_reference(level_features(gl, fit_features),
                                                            points_to_level(sh - o, f)))
        report(progress, i + 1, total)
    texture = build_texture_model(colour, texture_variance)
    levels = []
    for s, r, gt in zip(scales, refs, grey, strict=True):
        app = build_texture_model(gt, texture_variance)
        levels.append(FittingLevel(s, r, app, app.reconstruction_error(gt),
                                   leave_one_out_residuals(gt, texture_variance)))
    if texture.n_modes == 0 or any(lv.appearance.n_modes == 0 for lv in levels):
        raise ModelError("the annotated frames' textures do not vary (the same image repeated?)")
    report(progress, M + 1, total)

    from aamcore.model.detect import calibrate_box  # local: detect imports nothing of model, keep it light

    calib = calibrate_box(images, shapes, full.mean)
    report(progress, total, total)
    return AAM(full=full, upper=upper, lower=lower, texture=texture, reference=reference,
               levels=levels, box_calibration=calib, n_train=M, fit_features=fit_features,
               lower_ratio_mean=float(np.mean(lower_upper_ratios(upper, lower, shapes))))


def lower_upper_ratios(upper: ShapeModel, lower: ShapeModel, shapes) -> np.ndarray:
    """``s_lower / s_upper`` of each of ``(N, 68, 2)`` shapes under the two subset models
    (:func:`aamcore.transfer.pose.lower_ratios` for an AAM; its mean is the model's
    ``lower_ratio_mean``)."""
    shapes = np.asarray(shapes, dtype=np.float64).reshape(-1, IBUG68.n_points, 2)
    out = np.empty(len(shapes))
    for i, s in enumerate(shapes):  # 2 Procrustes fits per frame, no pixels involved
        out[i] = lower.project(s[IBUG68.lower])[1][0] / upper.project(s[IBUG68.upper])[1][0]
    return out


def leave_one_out_residuals(textures: np.ndarray, variance: float) -> np.ndarray:
    """RMS residual of each texture under the PCA (keeping ``variance``) of the others.

    All from the ``M x M`` Gram matrix (no ``M`` rebuilds over ``D`` values): for held-out
    ``i`` the others' centred Gram matrix gives their modes, and the held-out texture's
    projection on them is a combination of its dot products with the others.
    """
    from aamcore.model.shape import n_components_for

    x = np.asarray(textures, dtype=np.float64).reshape(len(textures), -1)
    M, D = x.shape
    if M < 3:
        return np.zeros(0)
    y = x - x.mean(0)
    G = y @ y.T
    out = np.empty(M)
    for i in range(M):
        S = np.delete(np.arange(M), i)
        Gs = G[np.ix_(S, S)]
        gi = G[S, i]
        ms = Gs.mean(1)
        mss = Gs.mean()
        Gc = Gs - ms[:, None] - ms[None, :] + mss
        gc = gi - gi.mean() - ms + mss
        norm2 = G[i, i] - 2 * gi.mean() + mss
        w, u = np.linalg.eigh(Gc)
        order = np.argsort(w)[::-1]
        w, u = np.clip(w[order], 0, None), u[:, order]
        k = n_components_for(w / max(M - 2, 1), variance)
        k = min(k, int((w > w[0] * 1e-12).sum())) if w[0] > 0 else 0
        c = (u[:, :k].T @ gc) / np.sqrt(w[:k])
        out[i] = np.sqrt(max(norm2 - float(c @ c), 0.0) / D)
    return out
