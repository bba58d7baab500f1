"""Shapes: similarity transforms, generalised Procrustes alignment and the PCA shape model.

Conventions (docs/ARCHITECTURE.md): points are ``(n, 2)`` float64 ``(x, y)``; a global
similarity is ``(scale, rotation, tx, ty)`` with rotation in radians, applied as
``points = scale * R(rotation) @ x + t``.

The shape model keeps the 4 global similarity parameters apart from the non-rigid ones
(Matthews & Baker 2004, "Active Appearance Models Revisited", §4.2): the non-rigid basis is
orthogonalised against the orthonormal similarity basis of the mean shape, so that the
two parameter sets do not trade off against each other.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from aamcore.errors import ModelError


# --------------------------------------------------------------------------- similarity
def rotation(angle: float) -> np.ndarray:
    """2x2 rotation matrix of ``angle`` radians."""
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s], [s, c]])


def apply_similarity(points: np.ndarray, similarity) -> np.ndarray:
    """Apply ``(scale, rotation, tx, ty)`` to ``(..., n, 2)`` points."""
    s, a, tx, ty = similarity
    m = s * rotation(a)
    return points @ m.T + np.array([tx, ty])


def invert_similarity(similarity) -> np.ndarray:
    """The inverse of a similarity, as ``(scale, rotation, tx, ty)``."""
    s, a, tx, ty = similarity
    t = -(rotation(-a) @ np.array([tx, ty])) / s
    return np.array([1.0 / s, -a, t[0], t[1]])


def compose_similarity(outer, inner) -> np.ndarray:
    """``outer ∘ inner``: first ``inner`` then ``outer``."""
    s1, a1, tx1, ty1 = outer
    s2, a2, tx2, ty2 = inner
    t = s1 * (rotation(a1) @ np.array([tx2, ty2])) + np.array([tx1, ty1])
    return np.array([s1 * s2, a1 + a2, t[0], t[1]])


def align_similarity(source: np.ndarray, target: np.ndarray) -> np.ndarray:
    """Least-squares similarity mapping ``source`` points onto ``target`` (Umeyama, no reflection).

    Parameters
    ----------
    source, target : (n, 2) ndarray

    Returns
    -------
    ndarray
        ``(scale, rotation, tx, ty)`` such that ``apply_similarity(source, sim) ~ target``.
    """
    # In complex form the optimal similarity is one complex number z = sum(conj(a) b)/|a|^2
    # over the centred shapes, which has no reflection by construction.
    zs = source[:, 0] + 1j * source[:, 1]
    zt = target[:, 0] + 1j * target[:, 1]
    ms, mt = zs.sum() / len(zs), zt.sum() / len(zt)
    za, zb = zs - ms, zt - mt
    den = np.vdot(za, za).real
    if not den > 0:
        raise ModelError("cannot align a degenerate shape (all points equal)")
    z = np.vdot(za, zb) / den
    t = mt - z * ms
    return np.array([abs(z), np.angle(z), t.real, t.imag])


# --------------------------------------------------------------------------- Procrustes
def check_shapes(shapes: np.ndarray, what: str = "shape") -> np.ndarray:
    """Validate ``(N, n, 2)`` shapes: finite, not all points equal, not collinear.

    Raises
    ------
    ModelError
        Naming the first bad shape.
    """
    shapes = np.asarray(shapes, dtype=np.float64)
    if shapes.ndim != 3 or shapes.shape[-1] != 2 or shapes.shape[1] < 3:
        raise ModelError(f"{what}s must be an (N, n>=3, 2) array, got shape {shapes.shape}")
    bad = ~np.isfinite(shapes).all(axis=(1, 2))
    if bad.any():
        raise ModelError(f"{what} {int(np.argmax(bad))} has NaN or infinite coordinates")
    c = shapes - shapes.mean(1, keepdims=True)
    # Singular values of each centred shape: a collinear (or single-point) shape has
    # its second singular value ~0 relative to its size.
    sv = np.linalg.svd(c, compute_uv=False)
    size = np.maximum(sv[:, 0], 1e-300)
    if (sv[:, 0] < 1e-9).any():
        raise ModelError(f"{what} {int(np.argmax(sv[:, 0] < 1e-9))} is degenerate: all points are equal")
    col = sv[:, 1] / size < 1e-6
    if col.any():
        raise ModelError(f"{what} {int(np.argmax(col))} is degenerate: its points are collinear")
    return shapes


def generalized_procrustes(shapes: np.ndarray, max_iters: int = 20, tol: float = 1e-10):
    """Generalised Procrustes alignment of ``(N, n, 2)`` shapes.

    Every shape is aligned by a similarity to the running mean, the mean is re-centred and
    re-normalised to the average size of the input shapes, until the mean stops moving.

    Returns
    -------
    aligned : (N, n, 2) ndarray
        Shapes in the frame of the mean.
    mean : (n, 2) ndarray
        Centred mean shape, of the average (RMS) size of the inputs.
    """
    shapes = check_shapes(shapes)
    c = shapes - shapes.mean(1, keepdims=True)
    size = np.sqrt((c**2).sum((1, 2))).mean()  # keep the model in pixels of a typical frame
    mean = c[0] / np.linalg.norm(c[0]) * size
    aligned = c
    for _ in range(max_iters):
        aligned = np.stack([apply_similarity(x, align_similarity(x, mean)) for x in c])
        new = aligned.mean(0)
        new -= new.mean(0)
        # Keep the orientation of the first reference but its size fixed: without this
        # normalisation GPA shrinks the mean at each iteration.
        new *= size / np.linalg.norm(new)
        new = apply_similarity(new, align_similarity(new, mean))
        done = np.linalg.norm(new - mean) < tol * size
        mean = new
        if done:
            break
    return aligned, mean


def similarity_basis(mean: np.ndarray) -> np.ndarray:
    """Orthonormal basis (4, 2n) of the similarity tangent space at ``mean`` (Matthews & Baker).

    Rows: scale (the mean itself), rotation (mean turned by 90°), x and y translation.
    ``mean`` must be centred for the rows to be orthogonal.
    """
    n = len(mean)
    b = np.zeros((4, n, 2))
    b[0] = mean
    b[1] = np.stack([-mean[:, 1], mean[:, 0]], 1)
    b[2, :, 0] = 1
    b[3, :, 1] = 1
    q, _ = np.linalg.qr(b.reshape(4, -1).T)
    return q.T


# --------------------------------------------------------------------------- model
@dataclass
class ShapeModel:
    """PCA shape model with a separate global similarity.

    ``points = scale * R(rotation) @ (mean + (params @ components).reshape(n, 2)) + t``

    Attributes
    ----------
    mean : (n, 2) ndarray
        Centred mean shape, at the average size of the training shapes (pixels).
    components : (k, 2n) ndarray
        Orthonormal non-rigid modes, orthogonal to the similarity basis of the mean,
        flattened as ``[x0, y0, x1, y1, ...]``.
    eigenvalues : (k,) ndarray
        Variance of each mode over the training shapes (pixels², in the mean's frame).
    """

    mean: np.ndarray
    components: np.ndarray
    eigenvalues: np.ndarray

    @property
    def n_points(self) -> int:
        return len(self.mean)

    @property
    def n_modes(self) -> int:
        return len(self.eigenvalues)

    def instance(self, params=None, similarity=None) -> np.ndarray:
        """Shape of ``params`` (non-rigid), placed by ``similarity`` if given.

        ``params`` may be ``(k,)`` or batched ``(..., k)``; fewer than ``k`` values use the
        leading modes.
        """
        if params is None:
            x = self.mean.copy()
        else:
            params = np.asarray(params, dtype=np.float64)
            k = params.shape[-1]
            x = self.mean + (params @ self.components[:k]).reshape(params.shape[:-1] + self.mean.shape)
        if similarity is not None:
            x = apply_similarity(x, similarity)
        return x

    def project(self, points: np.ndarray, n_iters: int = 2):
        """Non-rigid parameters and global similarity that best reproduce ``points``.

        Alternates a Procrustes fit of the similarity with a projection of the aligned
        shape on the (orthonormal) modes; two rounds reach the joint optimum to well
        under 1e-3 px because the modes are orthogonal to the similarity directions.

        Returns
        -------
        params : (k,) ndarray
        similarity : (4,) ndarray
            ``(scale, rotation, tx, ty)``
        """
        points = np.asarray(points, dtype=np.float64)
        # Complex form: a similarity of centred points is one complex factor w (scale and
        # rotation) plus the centroid; the mean and the modes are centred by construction.
        z = points[:, 0] + 1j * points[:, 1]
        zbar = z.sum() / len(z)
        zc = z - zbar
        mean_flat = self.mean.ravel()
        target = self.mean[:, 0] + 1j * self.mean[:, 1]
        for _ in range(max(n_iters, 1)):
            den = np.vdot(target, target).real
            w = np.vdot(target, zc) / den
            if not (den > 0 and abs(w) > 0):
                raise ModelError("cannot project a degenerate shape (all points equal)")
            aligned = zc / w
            params = self.components @ (np.stack([aligned.real, aligned.imag], 1).ravel() - mean_flat)
            t = mean_flat + params @ self.components
            target = t[0::2] + 1j * t[1::2]
        w = np.vdot(target, zc) / np.vdot(target, target).real
        return params, np.array([abs(w), np.angle(w), zbar.real, zbar.imag])

    def clipped(self, params: np.ndarray, n_std: float = 3.0) -> np.ndarray:
        """``params`` limited to ``±n_std`` standard deviations of each mode."""
        lim = n_std * np.sqrt(self.eigenvalues)
        return np.clip(params, -lim, lim)

    def plausible(self, params: np.ndarray, n_std: float = 3.0) -> bool:
        """True when every parameter lies within ``±n_std`` standard deviations."""
        return bool(np.all(np.abs(params) <= n_std * np.sqrt(self.eigenvalues)))

    def to_arrays(self, prefix: str) -> dict:
        return {f"{prefix}mean": self.mean, f"{prefix}components": self.components,
                f"{prefix}eigenvalues": self.eigenvalues}

    @classmethod
    def from_arrays(cls, arrays, prefix: str) -> ShapeModel:
        return cls(np.asarray(arrays[f"{prefix}mean"], dtype=np.float64),
                   np.asarray(arrays[f"{prefix}components"], dtype=np.float64),
                   np.asarray(arrays[f"{prefix}eigenvalues"], dtype=np.float64))


def n_components_for(eigenvalues: np.ndarray, variance: float) -> int:
    """Smallest number of leading modes explaining at least ``variance`` of the total."""
    if not 0 < variance <= 1:
        raise ModelError(f"variance fraction must be in (0, 1], got {variance}")
    total = eigenvalues.sum()
    if total <= 0:
        return 0
    frac = np.cumsum(eigenvalues) / total
    return min(int(np.searchsorted(frac, variance - 1e-12)) + 1, len(eigenvalues))


def build_shape_model(shapes: np.ndarray, variance: float = 0.95, max_modes: int | None = None) -> ShapeModel:
    """Generalised Procrustes + PCA keeping ``variance`` of the non-rigid variance.

    Parameters
    ----------
    shapes : (N, n, 2) ndarray
        Training shapes (image pixels).
    variance : float
        Fraction of the variance to keep (0.95 by default, METHOD §2).
    max_modes : int, optional
        Upper bound on the number of modes.

    Returns
    -------
    ShapeModel
    """
    aligned, mean = generalized_procrustes(shapes)
    n = mean.shape[0]
    d = (aligned - mean).reshape(len(aligned), 2 * n)
    # Remove any residual similarity component before PCA so that the modes are
    # orthogonal to the similarity basis (Procrustes leaves a second-order part).
    sb = similarity_basis(mean)
    d = d - (d @ sb.T) @ sb
    _, sv, vt = np.linalg.svd(d, full_matrices=False)
    ev = sv**2 / max(len(d) - 1, 1)
    k = n_components_for(ev, variance)
    if max_modes is not None:
        k = min(k, max_modes)
    k = max(k, 1) if ev[0] > 0 else 0
    comps = vt[:k]
    # Re-orthogonalise against the similarity basis to machine precision.
    comps = comps - (comps @ sb.T) @ sb
    comps, _ = np.linalg.qr(comps.T)
    comps = comps.T
    # Keep the PCA signs/order: QR may flip signs; make the largest |entry| positive.
    sign = np.sign(comps[np.arange(k), np.abs(comps).argmax(1)])
    comps *= sign[:, None]
    return ShapeModel(mean=mean, components=comps, eigenvalues=ev[:k])
