"""Piecewise-affine warp between a frame and the reference frame of a model.

The reference frame is the full mean shape, scaled so that the pixel mask of its
triangles holds about ``reference_pixels`` pixels, over one Delaunay triangulation of
that shape (METHOD §2).  For every mask pixel the containing triangle and barycentric
coordinates are precomputed once, so that warping a frame into the reference frame is
one gather and one ``cv2.remap`` over the mask pixels only.

Texture layout: a texture is ``(n_pixels, C)`` in mask order (row-major over the
reference image), ``C = 3`` for colour, 1 (or a flat vector) for grey.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from aamcore.errors import ModelError

_MARGIN = 2  # pixels of border around the shape in the reference image


@dataclass
class ReferenceFrame:
    """The shape-normalised frame textures live in.

    Attributes
    ----------
    shape : (n, 2) ndarray
        Reference shape (pixels of the reference image).
    triangles : (T, 3) int ndarray
        Delaunay triangulation of the reference shape (vertex indices).
    mask : (h, w) bool ndarray
        Pixels whose centre lies inside a triangle.
    pixel_triangle : (N,) int ndarray
        Triangle of each mask pixel (mask order).
    barycentric : (N, 3) ndarray
        Barycentric coordinates of each mask pixel in its triangle.
    """

    shape: np.ndarray
    triangles: np.ndarray
    mask: np.ndarray
    pixel_triangle: np.ndarray
    barycentric: np.ndarray

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_shape(cls, shape: np.ndarray, triangles: np.ndarray | None = None) -> ReferenceFrame:
        """Reference frame over ``shape`` (already placed in reference pixels).

        Parameters
        ----------
        shape : (n, 2) ndarray
            Vertex positions; the image is sized to hold them plus a small margin.
        triangles : (T, 3) int ndarray, optional
            Triangulation to use (Delaunay of ``shape`` if omitted).
        """
        shape = np.asarray(shape, dtype=np.float64)
        if triangles is None:
            from scipy.spatial import Delaunay  # lazily: only building a model needs it

            triangles = Delaunay(shape).simplices
        triangles = np.asarray(triangles, dtype=np.int64)
        w = int(np.ceil(shape[:, 0].max())) + _MARGIN + 1
        h = int(np.ceil(shape[:, 1].max())) + _MARGIN + 1
        ys, xs = np.mgrid[0:h, 0:w]
        pix = np.stack([xs.ravel(), ys.ravel()], 1).astype(np.float64)
        tri_idx, bary = _locate(shape, triangles, pix)
        inside = tri_idx >= 0
        mask = inside.reshape(h, w)
        return cls(shape=shape, triangles=triangles, mask=mask,
                   pixel_triangle=tri_idx[inside], barycentric=bary[inside])

    def tables(self, prefix: str = "") -> dict:
        """The per-pixel lookup tables, for saving with a model (so loading needs no
        :func:`_locate`, ~0.1-0.3 s per reference frame)."""
        iy, ix = self._nearest_index()
        return {f"{prefix}mask": self.mask, f"{prefix}pixel_triangle": self.pixel_triangle.astype(np.int32),
                f"{prefix}barycentric": self.barycentric,
                f"{prefix}nearest": np.stack([iy, ix]).astype(np.int32)}

    @classmethod
    def from_tables(cls, shape, triangles, mask, pixel_triangle, barycentric, nearest=None) -> ReferenceFrame:
        """A reference frame from saved :meth:`tables` (checked against the shape's size)."""
        shape = np.asarray(shape, dtype=np.float64)
        triangles = np.asarray(triangles, dtype=np.int64)
        mask = np.asarray(mask, dtype=bool)
        w = int(np.ceil(shape[:, 0].max())) + _MARGIN + 1
        h = int(np.ceil(shape[:, 1].max())) + _MARGIN + 1
        tri = np.asarray(pixel_triangle, dtype=np.int64)
        bary = np.asarray(barycentric, dtype=np.float64)
        if (mask.shape != (h, w) or len(tri) != int(mask.sum()) or bary.shape != (len(tri), 3)
                or (len(tri) and (tri.min() < 0 or tri.max() >= len(triangles)))):
            raise ModelError("saved warp tables do not match the reference shape")
        ref = cls(shape=shape, triangles=triangles, mask=mask, pixel_triangle=tri, barycentric=bary)
        if nearest is not None:
            nearest = np.asarray(nearest, dtype=np.intp)
            if nearest.shape != (2, h, w) or nearest.min() < 0 or nearest[0].max() >= h or nearest[1].max() >= w:
                raise ModelError("saved warp tables do not match the reference shape")
            # The nearest-mask-pixel lookup of extend(): saved, so no scipy.ndimage at load.
            object.__setattr__(ref, "_nearest_cache", (nearest[0], nearest[1]))
        return ref

    @classmethod
    def from_mean(cls, mean: np.ndarray, reference_pixels: int = 9000, triangles=None) -> ReferenceFrame:
        """Reference frame of a (centred) mean shape scaled to ~``reference_pixels`` mask pixels."""
        mean = np.asarray(mean, dtype=np.float64)
        if triangles is None:
            from scipy.spatial import Delaunay

            triangles = Delaunay(mean).simplices
        tris = np.asarray(triangles)
        v = mean[tris]
        area = 0.5 * np.abs((v[:, 1, 0] - v[:, 0, 0]) * (v[:, 2, 1] - v[:, 0, 1])
                            - (v[:, 2, 0] - v[:, 0, 0]) * (v[:, 1, 1] - v[:, 0, 1])).sum()
        if not area > 0:
            raise ModelError("the mean shape has zero area")
        scale = np.sqrt(reference_pixels / area)
        shape = mean * scale
        shape = shape - shape.min(0) + _MARGIN
        return cls.from_shape(shape, tris)

    def scaled(self, factor: float) -> ReferenceFrame:
        """The same triangulation over the reference shape scaled by ``factor`` (a pyramid level)."""
        s = self.shape - self.shape.min(0)
        return ReferenceFrame.from_shape(s * factor + _MARGIN, self.triangles)

    # ------------------------------------------------------------------ properties
    @property
    def n_pixels(self) -> int:
        return int(self.mask.sum())

    @property
    def image_shape(self) -> tuple:
        return self.mask.shape

    @property
    def pixel_vertices(self) -> np.ndarray:
        """(N, 3) vertex indices of each mask pixel's triangle."""
        return self.triangles[self.pixel_triangle]

    @property
    def blend_matrix(self):
        """Sparse ``(N, n)`` matrix of barycentric weights: pixel positions = ``W @ shape``."""
        W = getattr(self, "_blend", None)
        if W is None:
            from scipy.sparse import csr_matrix

            N = len(self.pixel_triangle)
            W = csr_matrix((self.barycentric.ravel(), (np.repeat(np.arange(N), 3),
                            self.pixel_vertices.ravel())), shape=(N, len(self.shape)))
            object.__setattr__(self, "_blend", W)
        return W

    def sampling_points(self, shape: np.ndarray) -> np.ndarray:
        """Where each mask pixel lands in a frame whose landmarks are ``shape``: (N, 2)."""
        shape = np.asarray(shape, dtype=np.float64)
        # A gather and three products: the same numbers as ``blend_matrix @ shape`` without
        # importing scipy.sparse (~0.3 s of start-up on the transfer path).
        v, b = self._vertices(), self.barycentric
        return (b[:, 0:1] * shape[v[:, 0]] + b[:, 1:2] * shape[v[:, 1]] + b[:, 2:3] * shape[v[:, 2]])

    def _vertices(self):
        v = getattr(self, "_vertex_cache", None)
        if v is None:
            v = self.pixel_vertices
            object.__setattr__(self, "_vertex_cache", v)
        return v

    # ------------------------------------------------------------------ warps
    def warp_to_reference(self, image: np.ndarray, shape: np.ndarray,
                          border: int = cv2.BORDER_REPLICATE) -> np.ndarray:
        """Sample ``image`` under ``shape`` into the reference frame (bilinear).

        Parameters
        ----------
        image : (H, W) or (H, W, C) ndarray
        shape : (n, 2) ndarray
            The frame's landmarks.

        Returns
        -------
        ndarray
            ``(N,)`` or ``(N, C)`` texture in mask order, float32.
        """
        p = self.sampling_points(np.asarray(shape, dtype=np.float64)).astype(np.float32)
        # Only the face's box is converted to float: converting a whole HD frame cost
        # 8 ms (1080x1920) against ~0.3 ms for the box.  Bilinear sampling reads pixels
        # floor(p) and floor(p) + 1 and the box is clipped to the image, so a coordinate
        # outside the box is outside the image too and the border rule sees the same edge;
        # subtracting the integer corner from float32 coordinates is exact: the same
        # samples, bit for bit.
        H, W = image.shape[:2]
        x0 = y0 = 0
        x1, y1 = W, H
        if len(p) and np.isfinite(p).all():
            lo, hi = np.floor(p.min(0)), np.ceil(p.max(0))
            x0, y0 = int(min(max(lo[0] - 1, 0), W - 1)), int(min(max(lo[1] - 1, 0), H - 1))
            x1, y1 = int(min(max(hi[0] + 2, x0 + 1), W)), int(min(max(hi[1] + 2, y0 + 1), H))
        crop = image[y0:y1, x0:x1]
        img = crop if crop.dtype == np.float32 else crop.astype(np.float32)
        # A (1, N) map makes cv2.remap sample only the mask pixels.
        return remap_points(img, p[:, 0] - np.float32(x0), p[:, 1] - np.float32(y0), border)

    def texture_to_image(self, texture: np.ndarray) -> np.ndarray:
        """Texture (mask order) -> reference image ``(h, w[, C])``, zero outside the mask."""
        texture = np.asarray(texture)
        out = np.zeros(self.mask.shape + texture.shape[1:], dtype=texture.dtype)
        out[self.mask] = texture
        return out

    def image_to_texture(self, image: np.ndarray) -> np.ndarray:
        """Reference image -> texture in mask order."""
        return image[self.mask]

    def warp_to_image(self, texture: np.ndarray, shape: np.ndarray, image_size: tuple,
                      fill_outside: bool = True):
        """Warp a reference texture onto a frame whose landmarks are ``shape`` (for synthesis).

        For every pixel in the shape's bounding box the containing triangle of ``shape``
        (same triangulation as the reference) is found by rasterising triangle indices,
        its inverse affine map gives the reference-frame position, and ``cv2.remap``
        samples the reference image there.

        Parameters
        ----------
        texture : (N,) or (N, C) ndarray
            Texture in mask order (or an ``(h, w[, C])`` reference image).
        shape : (n, 2) ndarray
            Target landmarks in the frame.
        image_size : (H, W)
            Size of the output frame.
        fill_outside : bool
            Extend the texture a few pixels past the mask first, so that bilinear
            sampling at the face outline does not blend in black.

        Returns
        -------
        image : (H, W[, C]) float32 ndarray
            The warped texture, zero where not covered.
        coverage : (H, W) bool ndarray
            Pixels covered by the face.
        """
        H, W = int(image_size[0]), int(image_size[1])
        shape = np.asarray(shape, dtype=np.float64)
        texture = np.asarray(texture)
        if fill_outside and texture.shape[:2] != self.mask.shape:
            # texture_to_image then extend, in one gather (each reference pixel takes its
            # nearest mask pixel's value): the same image, one full-size pass fewer.
            ref = np.asarray(texture, dtype=np.float32)[self._extended_order()]
        else:
            ref = texture if texture.shape[:2] == self.mask.shape else self.texture_to_image(texture)
            ref = np.asarray(ref, dtype=np.float32)
            if fill_outside:
                ref = self.extend(ref)
        x0 = max(int(np.floor(shape[:, 0].min())), 0)
        y0 = max(int(np.floor(shape[:, 1].min())), 0)
        x1 = min(int(np.ceil(shape[:, 0].max())) + 1, W)
        y1 = min(int(np.ceil(shape[:, 1].max())) + 1, H)
        out = np.zeros((H, W) + ref.shape[2:], dtype=np.float32)
        cover = np.zeros((H, W), dtype=bool)
        if x1 <= x0 or y1 <= y0:
            return out, cover
        idx = rasterize_triangles(shape - [x0, y0], self.triangles, (y1 - y0, x1 - x0))
        inside = idx >= 0
        if not inside.any():
            return out, cover
        A = _affines(shape, self.shape, self.triangles)  # frame -> reference, (T, 2, 3)
        ys, xs = np.nonzero(inside)
        a = A[idx[ys, xs]]
        fx = xs + x0
        fy = ys + y0
        mx = (a[:, 0, 0] * fx + a[:, 0, 1] * fy + a[:, 0, 2]).astype(np.float32)
        my = (a[:, 1, 0] * fx + a[:, 1, 1] * fy + a[:, 1, 2]).astype(np.float32)
        vals = remap_points(ref, mx, my)
        out[fy, fx] = vals
        cover[fy, fx] = True
        return out, cover

    def extend(self, ref_image: np.ndarray, width: int | None = None) -> np.ndarray:
        """Reference image with mask values copied to nearby outside pixels (nearest mask pixel).

        Used before bilinear sampling or gradients near the mask border.
        """
        idx = self._nearest_index()
        if ref_image.ndim == 2:
            return ref_image[idx[0], idx[1]]
        return ref_image[idx[0], idx[1], :]

    def _extended_order(self):
        """``(h, w)`` mask-order index of each reference pixel's nearest mask pixel."""
        order = getattr(self, "_extended_cache", None)
        if order is None:
            flat = np.full(self.mask.shape, -1, dtype=np.intp)
            flat[self.mask] = np.arange(int(self.mask.sum()))
            iy, ix = self._nearest_index()
            order = flat[iy, ix]
            object.__setattr__(self, "_extended_cache", order)
        return order

    def _nearest_index(self):
        cache = getattr(self, "_nearest_cache", None)
        if cache is None:
            from scipy.ndimage import distance_transform_edt

            _, ind = distance_transform_edt(~self.mask, return_indices=True)
            cache = (ind[0], ind[1])
            object.__setattr__(self, "_nearest_cache", cache)
        return cache

    def gradient(self, textures: np.ndarray) -> np.ndarray:
        """Spatial gradient of textures in the reference frame.

        Parameters
        ----------
        textures : (K, N) ndarray
            Grey textures in mask order.

        Returns
        -------
        (K, N, 2) ndarray
            ``(d/dx, d/dy)`` at each mask pixel (central differences on the texture
            extended past the mask, so border pixels see no artificial edge).
        """
        textures = np.atleast_2d(textures)
        K = len(textures)
        img = np.zeros((K,) + self.mask.shape, dtype=np.float64)
        img[:, self.mask] = textures
        iy, ix = self._nearest_index()
        img = img[:, iy, ix]
        gy, gx = np.gradient(img, axis=(1, 2))
        return np.stack([gx[:, self.mask], gy[:, self.mask]], -1)


# --------------------------------------------------------------------------- helpers
#: cv2.remap refuses maps of SHRT_MAX (32767) columns or more; point lists are folded
#: into rows of this many.
_REMAP_ROW = 8192


def remap_points(image: np.ndarray, x: np.ndarray, y: np.ndarray, border=cv2.BORDER_REPLICATE) -> np.ndarray:
    """Bilinear samples of ``image`` at the points ``(x, y)``: ``(K,)`` or ``(K, C)`` float32.

    One ``cv2.remap`` whatever ``K`` (a face of 500 px has ~200,000 pixels, beyond
    OpenCV's 32767-column limit of a map: the points are folded into rows).
    """
    x = np.asarray(x, dtype=np.float32).ravel()
    y = np.asarray(y, dtype=np.float32).ravel()
    k = len(x)
    if k < _REMAP_ROW:
        return cv2.remap(image, x[None], y[None], cv2.INTER_LINEAR, borderMode=border)[0]
    rows = -(-k // _REMAP_ROW)
    pad = rows * _REMAP_ROW - k
    mx = np.concatenate([x, np.zeros(pad, np.float32)]).reshape(rows, _REMAP_ROW)
    my = np.concatenate([y, np.zeros(pad, np.float32)]).reshape(rows, _REMAP_ROW)
    out = cv2.remap(image, mx, my, cv2.INTER_LINEAR, borderMode=border)
    return out.reshape((rows * _REMAP_ROW,) + out.shape[2:])[:k]


def _locate(shape: np.ndarray, triangles: np.ndarray, pix: np.ndarray, chunk: int = 4096):
    """Triangle index and barycentric coordinates of points ``pix`` (-1 when outside).

    Exact test of every (point, triangle) pair, in chunks: run once per reference frame
    (~15k pixels x ~110 triangles), so brute force is cheap and has no rasterisation
    ambiguity at shared edges.
    """
    v = shape[triangles]  # (T, 3, 2)
    e1 = v[:, 1] - v[:, 0]
    e2 = v[:, 2] - v[:, 0]
    det = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]
    det = np.where(np.abs(det) > 1e-12, det, np.nan)  # degenerate triangles contain nothing
    tri_idx = np.full(len(pix), -1, dtype=np.int64)
    bary = np.zeros((len(pix), 3))
    for s in range(0, len(pix), chunk):
        d = pix[s:s + chunk, None, :] - v[None, :, 0]  # (P, T, 2)
        l1 = (d[..., 0] * e2[:, 1] - d[..., 1] * e2[:, 0]) / det
        l2 = (e1[:, 0] * d[..., 1] - e1[:, 1] * d[..., 0]) / det
        l0 = 1 - l1 - l2
        b = np.stack([l0, l1, l2], -1)  # (P, T, 3)
        with np.errstate(invalid="ignore"):
            worst = np.nan_to_num(b.min(-1), nan=-np.inf)  # how far outside each triangle
        t = worst.argmax(1)
        ok = worst[np.arange(len(t)), t] >= -1e-9
        rows = np.flatnonzero(ok)
        tri_idx[s + rows] = t[rows]
        bb = np.clip(b[rows, t[rows]], 0, 1)
        bary[s + rows] = bb / bb.sum(1, keepdims=True)
    return tri_idx, bary


def rasterize_triangles(shape: np.ndarray, triangles: np.ndarray, size: tuple) -> np.ndarray:
    """``(h, w)`` int image holding, per pixel, the index of the triangle covering it (-1: none).

    One ``cv2.fillConvexPoly`` per triangle (a loop over ~100 triangles, not pixels);
    sub-pixel vertex positions via the ``shift`` argument.
    """
    h, w = int(size[0]), int(size[1])
    # int32 image via a float32 view: cv2 draws on CV_32S directly.
    out = np.full((h, w), -1, dtype=np.int32)
    shift = 8
    pts = np.round(np.asarray(shape) * (1 << shift)).astype(np.int32)
    tp = pts[triangles]
    for t in range(len(triangles)):
        cv2.fillConvexPoly(out, tp[t], int(t), lineType=cv2.LINE_8, shift=shift)
    return out


def _affines(src: np.ndarray, dst: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """Per-triangle affine maps ``(T, 2, 3)`` taking ``src`` triangles onto ``dst`` ones."""
    s = src[triangles]  # (T, 3, 2)
    d = dst[triangles]
    S = np.concatenate([s, np.ones(s.shape[:2] + (1,))], 2)  # (T, 3, 3): rows [x y 1]
    # Solve S @ A^T = d for A^T (3x2) per triangle; degenerate triangles get a least-squares map.
    try:
        At = np.linalg.solve(S, d)
    except np.linalg.LinAlgError:
        At = np.stack([np.linalg.lstsq(S[i], d[i], rcond=None)[0] for i in range(len(S))])
    return np.transpose(At, (0, 2, 1))
