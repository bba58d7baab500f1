"""Putting a synthesised face into a scene frame so that a viewer sees a real face (issue 17).

The plain composite (:func:`aamcore.transfer.composite.composite`) pastes the model's texture through a
blurred mask into the untouched scene.  Measured from outside (dlib on the exported video,
``benchmarks/transfer_quality.py``) that loses three things:

- **the scene's own jaw shows through**: where the scene's chin is lower than the
  synthesised one (a talking target clip), the scene's chin outline stays visible under the
  blend, and an independent landmarker follows the scene's jaw, not the transferred one
  (chin-to-nose r 0.92 in the transferred shapes, 0.47 in the export on lrbr4n);
- **skin detail**: the texture is a PCA reconstruction, smoother than real skin;
- **colour**: the model's mean colour differs from the scene's lighting.

:class:`SceneBlender` fixes the three in one pass over the face's bounding box:

1. **Scene warp** (:func:`warp_scene`): the scene frame is warped piecewise-affinely so its
   68 landmarks move onto the synthesised shape, over a Delaunay triangulation of the
   landmarks plus fixed anchor points on a box around the face (``margin`` face sizes out):
   the scene's jaw, neck and hairline follow the new face; outside the box the frame is
   the scene's own, bit for bit.
2. **Colour transfer**: a per-channel gain and offset fitted between the synthesised face
   and the warped scene on the ring just inside the mask edge (mean and standard deviation
   matched; the gain clipped to ``gain_range``), applied to the whole synthesised face.
3. **Detail layer**: on the skin, the synthesised face's high frequencies (above a Gaussian
   of ``detail_sigma`` pixels) are replaced by the warped scene's; the eyes and the inner
   mouth, whose state differs between the scene and the result (blinks, teeth), keep the
   synthesis alone (the weight fades over a few pixels around them).
4. The result is blended into the warped scene through the eroded, blurred face mask, as
   :func:`aamcore.transfer.composite.composite` does.
"""

from __future__ import annotations

import cv2
import numpy as np

from aamcore.model.warp import _affines, rasterize_triangles
from aamcore.transfer.composite import mask_alpha

__all__ = ["SceneBlender", "warp_scene", "scene_mesh", "folds", "delaunay", "anchor_points", "colour_transfer",
           "ring_mask", "face_sharpness"]

_EYES = (tuple(range(36, 42)), tuple(range(42, 48)))
_INNER_MOUTH = tuple(range(60, 68))
_OUTER_MOUTH = tuple(range(48, 60))


def anchor_points(points, margin: float = 0.35, image_size=None) -> np.ndarray:
    """16 fixed points on a box around the landmarks, ``margin`` face sizes out (clipped to
    the image when ``image_size`` is given)."""
    p = np.asarray(points, dtype=np.float64)
    lo, hi = p.min(0), p.max(0)
    size = float(np.sqrt(np.prod(hi - lo)))
    lo, hi = lo - margin * size, hi + margin * size
    if image_size is not None:
        H, W = image_size
        lo = np.maximum(lo, [0, 0])
        hi = np.minimum(hi, [W - 1, H - 1])
    t = np.linspace(0, 1, 5)
    xs, ys = lo[0] + t * (hi[0] - lo[0]), lo[1] + t * (hi[1] - lo[1])
    top = np.stack([xs, np.full(5, lo[1])], 1)
    bottom = np.stack([xs, np.full(5, hi[1])], 1)
    left = np.stack([np.full(3, lo[0]), ys[1:4]], 1)
    right = np.stack([np.full(3, hi[0]), ys[1:4]], 1)
    return np.concatenate([top, bottom, left, right])


def folds(S, D, triangles) -> int:
    """How many triangles with an anchor corner (outside the face) have opposite
    orientations in ``S`` and ``D``: a warp over them folds (the image tears)."""
    def area2(P):
        a, b, c = P[triangles[:, 0]], P[triangles[:, 1]], P[triangles[:, 2]]
        return (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])

    outside = (triangles >= len(S) - 16).any(1)
    return int((np.sign(area2(S)) != np.sign(area2(D)))[outside].sum())


def delaunay(points) -> np.ndarray:
    """Delaunay triangles ``(T, 3)`` (vertex indices) of 2-D points, with OpenCV's Subdiv2D.

    (scipy.spatial would do too, but importing it costs ~0.4 s of every command's
    start-up.)  Coinciding points (closed inner lips) are inserted once; their twins
    belong to no triangle.
    """
    p = np.asarray(points, dtype=np.float64)
    lo, hi = p.min(0) - 1, p.max(0) + 1
    sub = cv2.Subdiv2D((int(np.floor(lo[0])), int(np.floor(lo[1])),
                        int(np.ceil(hi[0] - lo[0])) + 2, int(np.ceil(hi[1] - lo[1])) + 2))
    p32 = np.ascontiguousarray(p, dtype=np.float32)  # what Subdiv2D holds, and the lookup keys
    sub.insert([(float(x), float(y)) for x, y in p32])
    corners = np.ascontiguousarray(np.asarray(sub.getTriangleList(), dtype=np.float32).reshape(-1, 2))
    # Map each corner back to its point: Subdiv2D returns the float32 coordinates it was
    # given, bit for bit, so each (x, y) pair read as one int64 is a key to look up
    # (sorted keys and a binary search; the stable sort makes a twin resolve to its first
    # point, the one Subdiv2D kept). The triangles that touch its virtual outer vertices
    # match no point and are dropped. Why not a distance matrix of corners to points: it
    # cost 1 ms of a 1.05 ms triangulation (450 x 84 on a demo frame), 3 % of a transfer.
    keys = p32.view(np.int64).ravel()
    order = np.argsort(keys, kind="stable")
    sorted_keys = keys[order]
    wanted = corners.view(np.int64).ravel()
    pos = np.minimum(np.searchsorted(sorted_keys, wanted), len(keys) - 1)
    ok = (sorted_keys[pos] == wanted).reshape(-1, 3).all(1)
    return order[pos].reshape(-1, 3)[ok].astype(np.int64)


def scene_mesh(scene_points, new_points, margin: float = 0.35, shape=None):
    """The scene warp's mesh: ``(S, D, triangles)``, the scene's and the new landmarks each
    followed by the 16 :func:`anchor_points` of both, and the Delaunay triangles of ``D``.

    The anchors' box is clipped to the image (``shape``: its ``(height, width)``, as
    ``image.shape[:2]``), unless that folds the mesh
    (:func:`folds`): where the face reaches the frame's edge (a chin at the bottom, a
    head leaving the shot), anchors clipped onto the edge lie between the scene's jaw and
    the new one, and the warp tore the hair and the neck (wild d18 onto d3: folds outside
    the face on 83 of 215 frames, 2 with this rule). The box then goes on past the edge.
    """
    src = np.asarray(scene_points, dtype=np.float64)
    dst = np.asarray(new_points, dtype=np.float64)
    both = np.concatenate([src, dst])

    def mesh(size):
        anchors = anchor_points(both, margin, size)
        S, D = np.concatenate([src, anchors]), np.concatenate([dst, anchors])
        tris = delaunay(D)
        return S, D, tris, folds(S, D, tris)

    clipped = mesh(shape)
    if shape is None or not clipped[3]:
        return clipped[:3]
    free = mesh(None)
    return (free if free[3] < clipped[3] else clipped)[:3]  # the one that folds less


def warp_scene(image: np.ndarray, scene_points, new_points, margin: float = 0.35, step: int = 4,
               interpolation: int = cv2.INTER_CUBIC):
    """Warp ``image`` so that ``scene_points`` move onto ``new_points`` (piecewise affine).

    Parameters
    ----------
    image : (H, W, C) uint8 ndarray
    scene_points, new_points : (n, 2) ndarray
    margin : float
        Anchor box distance from the landmarks, in face sizes (``sqrt`` of the bounding
        box area of both point sets).
    step : int
        The backward map is computed exactly every ``step`` pixels and bilinearly
        interpolated in between (the map is continuous and piecewise affine: the error is
        sub-pixel, near triangle edges only; 16x fewer pixels to locate).
    interpolation : int
        OpenCV's interpolation of the scene's pixels: bicubic by default.  Bilinear
        resampling at a fractional offset is a low-pass filter: it cost the skin detail
        the scene blender takes from the warped scene (variance of the Laplacian of a
        demo scene face shifted by half a pixel, against the frame: 0.44-0.46 bilinear,
        0.79-0.82 bicubic; docs/TRANSFER.md).

    Returns
    -------
    warped : (H, W, C) ndarray, same dtype
        Equal to ``image`` outside the anchor box.
    box : (y0, y1, x0, x1)
        The region that was warped.
    """
    H, W = image.shape[:2]
    S, D, tris = scene_mesh(scene_points, new_points, margin, shape=(H, W))
    anchors = D[-16:]
    x0, y0 = np.floor(anchors.min(0)).astype(int)
    x1, y1 = np.ceil(anchors.max(0)).astype(int) + 1
    x0, y0, x1, y1 = max(x0, 0), max(y0, 0), min(x1, W), min(y1, H)
    out = image.copy()
    if x1 <= x0 or y1 <= y0 or len(tris) == 0:
        return out, (0, 0, 0, 0)
    h, w = y1 - y0, x1 - x0
    hs, ws = -(-(h - 1) // step) + 1, -(-(w - 1) // step) + 1
    # Coarse grid of output pixels (the last row/column at the box's edge).
    gx = np.minimum(np.arange(ws) * step, w - 1).astype(np.float64)
    gy = np.minimum(np.arange(hs) * step, h - 1).astype(np.float64)
    # Triangles rasterised at the coarse grid's scale: pixel (j, i) of it is output (gx_i, gy_j).
    idx = rasterize_triangles((D - [x0, y0]) / step, tris, (hs, ws))
    edge = np.zeros((hs, ws), bool)
    edge[-1, :] = edge[:, -1] = True
    miss = idx < 0
    if miss.any():
        # Grid points a rasteriser left out (on an edge): the nearest triangle's map is exact enough.
        from_idx = idx.copy()
        for _ in range(2):
            miss = from_idx < 0
            if not miss.any():
                break
            shifted = np.maximum(np.roll(from_idx, 1, 0), np.roll(from_idx, 1, 1))
            from_idx = np.where(miss, shifted, from_idx)
        idx = from_idx
    A = _affines(D, S, tris).reshape(-1, 6)  # output -> scene
    inside = idx >= 0
    c = A[np.where(inside, idx, 0)]                          # (hs, ws, 6)
    X, Y = gx[None, :] + x0, gy[:, None] + y0
    mx = np.where(inside, c[..., 0] * X + c[..., 1] * Y + c[..., 2], X)
    my = np.where(inside, c[..., 3] * X + c[..., 4] * Y + c[..., 5], Y)
    # Bilinear upsampling of the coarse map to every pixel (exact at the grid points).
    fx = np.interp(np.arange(w), gx, np.arange(ws)).astype(np.float32)
    fy = np.interp(np.arange(h), gy, np.arange(hs)).astype(np.float32)
    FX, FY = np.meshgrid(fx, fy)
    MX = cv2.remap(mx.astype(np.float32), FX, FY, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    MY = cv2.remap(my.astype(np.float32), FX, FY, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    out[y0:y1, x0:x1] = cv2.remap(image, MX, MY, interpolation, borderMode=cv2.BORDER_REPLICATE)
    return out, (y0, y1, x0, x1)


def ring_mask(alpha: np.ndarray, width: int) -> np.ndarray:
    """Pixels fully inside the mask (alpha = 1) within ``width`` pixels of its soft edge."""
    full = (alpha >= 1).astype(np.uint8)
    k = np.ones((2 * width + 1, 2 * width + 1), np.uint8)
    return full.astype(bool) & ~cv2.erode(full, k, borderType=cv2.BORDER_CONSTANT, borderValue=0).astype(bool)


def colour_transfer(synth, reference, ring, gain_range=(0.7, 1.4)):
    """Per-channel gain and offset matching ``synth``'s mean and spread on ``ring`` to ``reference``'s.

    Returns ``(gain (C,), offset (C,))`` with ``corrected = gain * synth + offset``; the
    identity when the ring is empty.
    """
    C = synth.shape[2]
    if ring.sum() < 10:
        return np.ones(C, np.float32), np.zeros(C, np.float32)
    # OpenCV's masked mean and standard deviation (double accumulators) rather than numpy
    # on the ring's gathered pixels: the same statistics without two copies of the ring,
    # 0.5 -> 0.1 ms a frame.
    m = ring.astype(np.uint8)
    s_mean, s_std = (v.ravel()[:C] for v in cv2.meanStdDev(np.ascontiguousarray(synth, np.float32), mask=m))
    r_mean, r_std = (v.ravel()[:C] for v in cv2.meanStdDev(np.ascontiguousarray(reference, np.float32), mask=m))
    gain = np.clip(r_std / np.maximum(s_std, 1e-6), *gain_range)
    offset = r_mean - gain * s_mean
    return gain.astype(np.float32), offset.astype(np.float32)


def _feature_mask(points, shape, grow: float, mouth=_INNER_MOUTH):
    """1 inside the eyes and the mouth (grown by ``grow`` pixels), else 0: float32."""
    m = np.zeros(shape, np.uint8)
    for part in _EYES + (mouth,):
        poly = np.asarray(points)[list(part)]
        c = poly.mean(0)
        d = poly - c
        n = np.linalg.norm(d, axis=1, keepdims=True)
        poly = c + d * (1 + grow / np.maximum(n, 1e-6))
        cv2.fillConvexPoly(m, np.round(poly * 16).astype(np.int32), 1, cv2.LINE_AA, 4)
    return m.astype(np.float32)


class SceneBlender:
    """Scene warp + colour transfer + detail layer + mask blend (see the module docstring).

    Parameters
    ----------
    margin : float
        Anchor box of the scene warp, in face sizes out from the landmarks.
    detail_sigma : float
        Gaussian (as a fraction of the outer-eye-corner distance) splitting low from high
        frequencies for the detail layer; 0 turns the detail layer off.
    colour : bool
        Fit the colour transfer on the ring inside the mask.
    warp : bool
        Warp the scene onto the new shape (else the scene is used as it is).
    """

    def __init__(self, margin: float = 0.35, detail_sigma: float = 0.025, colour: bool = True,
                 warp: bool = True, gain_range=(0.7, 1.4), feature_gain: float = 2.0, features: bool = True,
                 mouth: str = "inner"):
        self.margin = float(margin)
        self.detail_sigma = float(detail_sigma)
        self.colour = bool(colour)
        self.warp = bool(warp)
        self.gain_range = gain_range
        self.feature_gain = float(feature_gain)
        self.features = bool(features)
        self.mouth = _OUTER_MOUTH if mouth == "outer" else _INNER_MOUTH

    def __call__(self, scene, scene_points, synth, coverage, points, sigma, truncate=2.5):
        """Blend: returns ``(image uint8 (H, W, 3), alpha float32 (H, W))``.

        ``scene_points`` may be None (no warp). ``sigma`` is the mask blur in pixels.
        """
        base = self._warped(scene, scene_points, points)
        alpha, (y0, y1, x0, x1) = mask_alpha(coverage, sigma, truncate)
        if y1 <= y0:
            return base.copy(), alpha
        # Work on the face's box only (plus the blur's reach).
        bs = base[y0:y1, x0:x1].astype(np.float32)
        points = np.asarray(points)
        blend, _ = self._blend_box(bs, synth[y0:y1, x0:x1], alpha[y0:y1, x0:x1], points - [x0, y0],
                                   float(np.linalg.norm(points[36] - points[45])), sigma)
        out = base if base is not scene else base.copy()  # the warped scene is ours already
        out[y0:y1, x0:x1] = np.clip(np.rint(blend), 0, 255).astype(np.uint8)
        return out, alpha

    def _warped(self, scene, scene_points, points):
        """The scene warped onto ``points`` (a new array), or ``scene`` itself (no warp)."""
        if self.warp and scene_points is not None and np.isfinite(scene_points).all():
            return warp_scene(scene, scene_points, points, self.margin)[0]
        return scene

    def _blend_box(self, bs, synth, a, points, iod, sigma):
        """Steps 2-4 on the face's box: ``(blend float32 (h, w, 3), keep (h, w))``.

        ``bs``: the (warped) scene's box, float32; ``synth``: the synthesis there;
        ``a``: the alpha there; ``points``: the landmarks in box coordinates.  ``keep`` is
        the weight with which the result holds the synthesis *without* the scene's fine
        detail (alpha times the feature weight): where it is 0 the scene's high
        frequencies pass through unchanged (:meth:`blend_reduced` relies on it).  ``iod``:
        the outer eye corners' distance, which scales the detail layer's Gaussian.
        """
        sy = synth.astype(np.float32)
        if self.colour:
            ring = ring_mask(a, max(int(round(2 * sigma)), 2))
            gain, offset = colour_transfer(sy, bs, ring, self.gain_range)
            sy = sy * gain + offset
        if self.detail_sigma > 0:
            ds = max(self.detail_sigma * iod, 0.8)
            k = 2 * int(np.ceil(3 * ds)) + 1
            hi_scene = bs - cv2.GaussianBlur(bs, (k, k), ds, borderType=cv2.BORDER_REPLICATE)
            hi_synth = sy - cv2.GaussianBlur(sy, (k, k), ds, borderType=cv2.BORDER_REPLICATE)
            if self.features:
                feat = _feature_mask(points, a.shape, grow=0.6 * ds + 1, mouth=self.mouth)
                feat = cv2.GaussianBlur(feat, (k, k), ds)
                w = (1 - np.clip(feat * 2, 0, 1))[..., None]
            else:
                w = np.ones(a.shape + (1,), np.float32)
            sy = sy + w * (hi_scene - hi_synth) + (1 - w) * (self.feature_gain - 1) * hi_synth
            keep = a * (1 - w[..., 0])
        else:
            keep = a
        return bs + a[..., None] * (np.clip(sy, 0, 255) - bs), keep

    def blend_reduced(self, scene, scene_points, points, synthesise, sigma_of, scale, truncate=2.5):
        """The blend of a large face computed on a copy scaled by ``scale`` (< 1).

        What a viewer sees of a face at, say, 1080x1920 is the scene's own skin detail
        (the detail layer puts it there) over the model's synthesis, whose texture holds
        no detail beyond its reference frame (a face of ~100 px).  So the scene is warped
        at full resolution, the synthesis, colour transfer, detail layer and mask are
        computed on the face's box scaled by ``scale`` (a quarter of the pixels at 0.5),
        and the change they make is scaled back up and added to the full-resolution warped
        scene.  The band of the scene's detail finer than the reduced copy resolves is
        kept wherever the scene's detail is kept (skin) and removed where the synthesis is
        (eyes, inner mouth: ``keep`` of :meth:`_blend_box`), so a target's own teeth or
        lids do not show through the transferred ones.  Outside the mask's reach the
        result is the warped scene, bit for bit, as in :meth:`__call__`.

        Parameters
        ----------
        scene : (H, W, 3) uint8 ndarray
        scene_points : (68, 2) ndarray or None
        points : (68, 2) ndarray
            The result's landmarks in the frame.
        synthesise : callable
            ``synthesise(points, (h, w)) -> (synth float (h, w, 3), coverage (h, w))``.
        sigma_of : callable
            ``sigma_of(points) -> float``: the mask blur for landmarks ``points``.
        scale : float
            In (0, 1).

        Returns
        -------
        image : (H, W, 3) uint8 ndarray
        alpha : (H, W) float32 ndarray
            The mask at full resolution (the reduced one scaled up).
        """
        base = self._warped(scene, scene_points, points)
        H, W = base.shape[:2]
        pts = np.asarray(points, dtype=np.float64)
        alpha = np.zeros((H, W), np.float32)
        # The face's box, with a margin for the resampling kernels.
        pad = int(np.ceil(4 / scale)) + 2
        x0, y0 = (int(max(np.floor(v) - pad, 0)) for v in pts.min(0))
        x1 = int(min(np.ceil(pts[:, 0].max()) + pad + 1, W))
        y1 = int(min(np.ceil(pts[:, 1].max()) + pad + 1, H))
        if x1 - x0 < 8 or y1 - y0 < 8:
            return base.copy(), alpha
        box = base[y0:y1, x0:x1].astype(np.float32)
        sw, sh = max(int(round((x1 - x0) * scale)), 1), max(int(round((y1 - y0) * scale)), 1)
        small = cv2.resize(box, (sw, sh), interpolation=cv2.INTER_AREA)
        f = np.array([sw / (x1 - x0), sh / (y1 - y0)])
        p = (pts - [x0, y0] + 0.5) * f - 0.5
        synth, cover = synthesise(p, (sh, sw))
        sigma = sigma_of(p)
        a, (b0, b1, c0, c1) = mask_alpha(cover, sigma, truncate)
        if b1 <= b0:
            return base.copy(), alpha
        delta = np.zeros_like(small)
        keep = np.zeros((sh, sw), np.float32)
        blend, keep[b0:b1, c0:c1] = self._blend_box(small[b0:b1, c0:c1], synth[b0:b1, c0:c1], a[b0:b1, c0:c1],
                                                    p - [c0, b0], float(np.linalg.norm(p[36] - p[45])), sigma)
        delta[b0:b1, c0:c1] = blend - small[b0:b1, c0:c1]

        def up(x, interpolation=cv2.INTER_LINEAR):
            return cv2.resize(x, (x1 - x0, y1 - y0), interpolation=interpolation)

        band = box - up(small, cv2.INTER_CUBIC)
        # The warped scene is a copy already (warp_scene): a second full-frame copy cost
        # 8 ms a 4K frame.
        out = base if base is not scene else base.copy()
        out[y0:y1, x0:x1] = np.clip(np.rint(box + up(delta, cv2.INTER_CUBIC) - up(keep)[..., None] * band),
                                    0, 255).astype(np.uint8)
        alpha[y0:y1, x0:x1] = up(a)
        return out, alpha


def face_sharpness(image: np.ndarray, points, shrink: float = 0.15) -> float:
    """Skin detail of a face: the variance of the grey Laplacian inside its outline.

    What the detail layer is judged by (its tests and ``benchmarks/transfer_quality.py``):
    a PCA texture blended without it is visibly smoother than the real scene.

    Parameters
    ----------
    image : (H, W, 3) uint8 ndarray
        RGB.
    points : (68, 2) array_like
        The face's landmarks; the outline is the jaw (0-16) and the brows (26-17), shrunk
        by ``shrink`` towards its centroid so that the background at its border does not count.
    shrink : float

    Returns
    -------
    float
        NaN when the landmarks are not all finite (a frame where no face was found).
    """
    p = np.asarray(points, dtype=np.float64)
    if not np.isfinite(p).all():
        return float("nan")
    poly = np.concatenate([p[0:17], p[26:16:-1]])
    c = poly.mean(0)
    poly = c + (poly - c) * (1 - shrink)
    grey = cv2.cvtColor(image, cv2.COLOR_RGB2GRAY).astype(np.float64)
    lap = cv2.Laplacian(grey, cv2.CV_64F, ksize=1)
    mask = np.zeros(grey.shape, np.uint8)
    cv2.fillPoly(mask, [np.round(poly).astype(np.int32)], 1)
    return float(lap[mask > 0].var())
