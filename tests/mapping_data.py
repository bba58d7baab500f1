"""Real parameter data for the mapping tests, made without the AAM module.

The reference landmarks of GRID speakers s1 (source) and s23 (target), every clip of
the bundled demo project (``tests/repo_data.py``), are Procrustes-aligned per
speaker, a PCA keeping 95 % of the variance is fitted to each speaker's
lower-face points, and every frame of s1 clip ``pripzn`` is
paired with the s23 ``priazn`` frame (almost the same sentence) whose mouth
opening and mouth width are nearest.  Several source frames may share one
target frame, exactly the situation the leave-one-out exclusion is for.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from sklearn.decomposition import PCA

import repo_data
from aamcore.markup import IBUG68

SOURCE_CLIP, TARGET_CLIP = "s1_pripzn", "s23_priazn"


def _load(speaker: str) -> dict[str, np.ndarray]:
    """Every demo clip's reference landmarks, keyed ``<speaker>_<clip>``, in name order.

    The order matters: the Procrustes alignment starts from the first shape.
    """
    return {f"{speaker}_{c}": repo_data.reference(speaker, c) for c in sorted(repo_data.DEMO_CLIPS[speaker])}


def _align(shape: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """Similarity-align one centred shape to a centred reference (least squares)."""
    # Complex-number form of 2-D Procrustes: the optimal scale*rotation is one complex factor.
    z, r = shape[:, 0] + 1j * shape[:, 1], ref[:, 0] + 1j * ref[:, 1]
    a = np.vdot(z, r) / np.vdot(z, z)
    w = a * z
    return np.column_stack([w.real, w.imag])


def procrustes(shapes: np.ndarray, iters: int = 10) -> np.ndarray:
    """Generalised Procrustes alignment of (N, n, 2) shapes to a unit-size mean."""
    x = shapes - shapes.mean(axis=1, keepdims=True)
    mean = x[0] / np.linalg.norm(x[0])
    for _ in range(iters):
        x = np.stack([_align(s, mean) for s in x])
        mean = x.mean(axis=0)
        mean /= np.linalg.norm(mean)
    return x


@dataclass
class PairData:
    """Paired source/target lower-face shape parameters.

    Attributes
    ----------
    X, Y : (M, a), (M, b) ndarray
        Source and target PCA parameters of the paired frames.
    source_ids, target_ids : list of (clip, index)
        The frames of each pair.
    src_mean, tgt_mean : (n, 2) ndarray
        The PCA means, as shapes.
    src_components, tgt_components : (a, 2n), (b, 2n) ndarray
        Orthonormal PCA bases (rows), flattened (x0, y0, x1, y1, ...).
    """

    X: np.ndarray
    Y: np.ndarray
    source_ids: list
    target_ids: list
    src_mean: np.ndarray
    tgt_mean: np.ndarray
    src_components: np.ndarray
    tgt_components: np.ndarray


def _speaker_model(speaker: str):
    clips = _load(speaker)
    names = list(clips)
    lower = np.concatenate([clips[c][:, IBUG68.lower] for c in names])
    full = np.concatenate([clips[c] for c in names])
    aligned = procrustes(lower)
    pca = PCA(n_components=0.95, svd_solver="full").fit(aligned.reshape(len(aligned), -1))
    params = pca.transform(aligned.reshape(len(aligned), -1))
    # Mouth features on the similarity-normalised full shape, z-scored per speaker
    # so that the two speakers' (different-sized) mouths are comparable.
    norm = procrustes(full)
    feat = np.column_stack([np.linalg.norm(norm[:, 62] - norm[:, 66], axis=1),
                            np.linalg.norm(norm[:, 48] - norm[:, 54], axis=1)])
    feat = (feat - feat.mean(0)) / feat.std(0)
    offsets = np.cumsum([0] + [len(clips[c]) for c in names])
    by_clip = {c: slice(offsets[i], offsets[i + 1]) for i, c in enumerate(names)}
    return pca, params, feat, by_clip


@lru_cache(maxsize=1)
def pair_data() -> PairData:
    """Build (and cache) the paired parameter data from the real landmarks."""
    spca, sparams, sfeat, sclips = _speaker_model("s1")
    tpca, tparams, tfeat, tclips = _speaker_model("s23")
    s, t = sclips[SOURCE_CLIP], tclips[TARGET_CLIP]
    d = np.linalg.norm(sfeat[s][:, None, :] - tfeat[t][None, :, :], axis=2)
    best = d.argmin(axis=1)                      # one target per source frame
    X = sparams[s]
    Y = tparams[t][best]
    n = len(IBUG68.lower)
    arrays = dict(X=X, Y=Y, src_mean=spca.mean_.reshape(n, 2), tgt_mean=tpca.mean_.reshape(n, 2),
                  src_components=spca.components_, tgt_components=tpca.components_)
    for a in arrays.values():
        # cached for the whole session: a test that changed them would change them for all
        a.setflags(write=False)
    return PairData(
        source_ids=[(SOURCE_CLIP, i) for i in range(len(X))],
        target_ids=[(TARGET_CLIP, int(j)) for j in best],
        **arrays,
    )
