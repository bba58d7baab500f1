"""Texture (appearance) model: PCA over shape-normalised textures.

Textures are sampled in the reference frame (:mod:`aamcore.model.warp`), ``(N, C)`` in mask
order, and flattened to ``N*C`` values (pixel-major: ``[r0, g0, b0, r1, ...]``) for PCA.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from aamcore.errors import ModelError
from aamcore.model.shape import n_components_for


@dataclass
class TextureModel:
    """PCA texture model.

    Attributes
    ----------
    mean : (D,) ndarray
        Mean texture, flattened (``D = n_pixels * n_channels``), 0-255 intensities.
    components : (k, D) ndarray
        Orthonormal modes.
    eigenvalues : (k,) ndarray
        Variance of each mode over the training textures.
    n_channels : int
        3 for colour (RGB), 1 for grey.
    """

    mean: np.ndarray
    components: np.ndarray
    eigenvalues: np.ndarray
    n_channels: int = 3

    @property
    def n_modes(self) -> int:
        return len(self.eigenvalues)

    @property
    def n_pixels(self) -> int:
        return len(self.mean) // self.n_channels

    def project(self, texture: np.ndarray) -> np.ndarray:
        """Parameters ``t`` of a texture ``(N, C)`` (or flat ``(D,)``); batched ``(M, N, C)`` too."""
        x = np.asarray(texture, dtype=np.float64)
        flat = x.reshape(-1, len(self.mean)) if x.size != len(self.mean) else x.reshape(1, -1)
        c = self.components
        # Work in the components' precision: promoting float32 modes to float64 would copy
        # the whole (k, D) matrix on every call (10x the cost of the product itself).
        t = ((flat - self.mean).astype(c.dtype, copy=False) @ c.T).astype(np.float64)
        return t[0] if x.size == len(self.mean) else t

    def instance(self, params=None) -> np.ndarray:
        """Texture ``(N, C)`` (``(N,)`` for grey) of parameters ``params`` (leading modes if fewer)."""
        x = self.mean.copy()
        if params is not None:
            params = np.asarray(params, dtype=np.float64)
            c = self.components[: params.shape[-1]]
            x = x + (params.astype(c.dtype) @ c).astype(np.float64)
        return x.reshape(-1, self.n_channels) if self.n_channels > 1 else x

    def reconstruction_error(self, texture: np.ndarray) -> np.ndarray:
        """RMS residual (intensity units) of textures after projection onto the model."""
        c = self.components.astype(np.float64)
        x = np.asarray(texture, dtype=np.float64).reshape(-1, len(self.mean)) - self.mean
        r = x - (x @ c.T) @ c
        return np.sqrt((r**2).mean(1))

    def to_arrays(self, prefix: str) -> dict:
        return {f"{prefix}mean": self.mean, f"{prefix}components": self.components,
                f"{prefix}eigenvalues": self.eigenvalues,
                f"{prefix}n_channels": np.array(self.n_channels)}

    @classmethod
    def from_arrays(cls, arrays, prefix: str) -> TextureModel:
        return cls(np.asarray(arrays[f"{prefix}mean"], dtype=np.float64),
                   np.asarray(arrays[f"{prefix}components"]),
                   np.asarray(arrays[f"{prefix}eigenvalues"], dtype=np.float64),
                   int(arrays[f"{prefix}n_channels"]))


def build_texture_model(textures: np.ndarray, variance: float = 0.95,
                        max_modes: int | None = None) -> TextureModel:
    """PCA of ``(M, N, C)`` (or ``(M, N)``) textures keeping ``variance`` of the variance.

    The SVD is taken of the ``M x D`` data matrix (M frames << D values), which costs
    ``O(M^2 D)``: a fraction of a second for 100 frames of 9,000 colour pixels.
    """
    x = np.asarray(textures, dtype=np.float64)
    if x.ndim not in (2, 3) or len(x) < 2:
        raise ModelError(f"need at least 2 textures of shape (N, C), got {x.shape}")
    n_channels = 1 if x.ndim == 2 else x.shape[2]
    flat = x.reshape(len(x), -1)
    mean = flat.mean(0)
    xc = flat - mean
    # Eigen-decomposition of the small M x M Gram matrix rather than an SVD of the wide
    # M x D matrix: same modes, ~20x faster with LAPACK on a 2-core machine.
    gram = xc @ xc.T
    w, u = np.linalg.eigh(gram)
    order = np.argsort(w)[::-1]
    w, u = np.clip(w[order], 0, None), u[:, order]
    ev = w / (len(x) - 1)
    k = n_components_for(ev, variance)
    if max_modes is not None:
        k = min(k, max_modes)
    k = min(k, int((w > w[0] * 1e-12).sum())) if w[0] > 0 else 0
    comps = (u[:, :k].T @ xc) / np.sqrt(w[:k])[:, None]
    # One QR pass restores orthonormality lost to round-off in the Gram matrix.
    q, r = np.linalg.qr(comps.T)
    comps = (q * np.sign(np.diag(r))).T
    # float32 modes: half the memory and file size; their round-off (1e-7) is far below
    # the model's own error, and the saved model is then bit-identical to the built one.
    return TextureModel(mean=mean, components=comps.astype(np.float32), eigenvalues=ev[:k],
                        n_channels=n_channels)
