"""Shape completion: the points the user has not touched follow the ones they dragged.

After each drag the tool re-predicts the untouched points from the dragged ones and a
shape model of the subject (PCA of its own annotations, :func:`completion_model`): the
dragged points are held (weight 1), the untouched ones are pulled weakly towards the
prediction the frame was shown with (``soft``), and the shape parameters carry a
Gaussian prior (``prior`` times ``p_k^2 / lambda_k``).  Without a model the prediction
itself is the only shape and the completion is a similarity: two dragged points place
the whole face.  Moving the jaw's worst point then moves the jaw, not one point of it.

The solve alternates a weighted similarity (model frame -> image) with a linear,
regularised least-squares solve for the parameters in the model frame (3 rounds).

What the model cannot reach is spread locally (``spread``): the dragged points' offsets
from the model's completion are interpolated to their untouched neighbours of the same
part (jaw, a brow, the nose, an eye, the lips) by a Gaussian kernel over the distance in
the face (in RMS face radii), so dragging one point of a contour the model gets wrong
also moves the points beside it.  Measured with the simulated annotator on demo frames
(GRID s1, an AAM of 9 frames; 15 frames): AAM predictions 111 -> 103 drags (0.1 radii),
a mean face on a box without a model 948 -> 528 (0.3 radii).  Wider with a model does
worse on GRID (0.15: 111, 0.2: 145); a completion by an AAM fit constrained to the dragged
points did worse than this one (benchmarks/README.md, annotation_effort).

While the subject has few annotations (1 to ``GENERIC_UNTIL - 1``) their PCA knows
nothing of a turn of the head or a mouth opening: the model then also varies as faces do
in general (dlib's 43 faces, :mod:`aamcore.model.generic_modes`, shrunk by
``GENERIC_SHRINK``; :func:`completion_model`).  The simulated annotator
(``benchmarks/annotation_effort.py``): d19 381 -> 331 moves (0.112 -> 0.097 of placing
every 5th frame), s18 263 -> 199, GRID s1 566 -> 449.
"""

from __future__ import annotations

import numpy as np

from aamcore.annotation.predict import subject_mean
from aamcore.model.generic_modes import GENERIC_DEVIATIONS, GENERIC_FACES
from aamcore.model.generic_shape import GENERIC_MEAN_SHAPE
from aamcore.model.shape import (
    ShapeModel,
    align_similarity,
    apply_similarity,
    build_shape_model,
    n_components_for,
    similarity_basis,
)

#: Weight of an untouched point's prediction against a dragged point's 1.
SOFT = 0.05
#: Weight of an untouched point in the pose (similarity) step.
RIGID_SOFT = 0.01
#: Strength of the shape prior (1: the Gaussian of the model's own variances).
PRIOR = 1.0
#: Width (RMS face radii) of the local spread of a drag beyond the model's completion,
#: with a shape model and without one (a similarity only: the spread does more of the work).
SPREAD = 0.1
SPREAD_NO_MODEL = 0.3
#: Below this many annotations the completion model also varies as faces in general do
#: (:func:`completion_model`), by this fraction of the generic faces' deviations.
GENERIC_UNTIL = 12
GENERIC_SHRINK = 0.2


def _part_index() -> np.ndarray:
    """Per point, its part for the spread: the lips are one part, and so is the nose."""
    from aamcore.markup import IBUG68

    names = list(IBUG68.groups)
    merged = {"inner_lips": "outer_lips", "nose_base": "nose_bridge"}
    part = np.zeros(IBUG68.n_points, int)
    for name, idx in IBUG68.groups.items():
        part[list(idx)] = names.index(merged.get(name, name))
    return part


def _spread(shape: np.ndarray, targets: np.ndarray, fixed: np.ndarray, width: float) -> np.ndarray:
    """``shape`` with the offsets ``targets - shape`` of the fixed points interpolated to
    the points of their parts (Gaussian kernel of ``width`` RMS radii); fixed points land
    on their targets."""
    r = targets[fixed] - shape[fixed]
    radius = float(np.sqrt(((shape - shape.mean(0)) ** 2).sum(1).mean()))
    if radius <= 0 or width <= 0:
        return shape
    d = np.linalg.norm(shape[:, None] - shape[None, fixed], axis=2) / radius
    k = np.exp(-0.5 * (d / width) ** 2)
    if len(shape) == 68:
        part = _part_index()
        k = k * (part[:, None] == part[None, fixed])
    # a little ridge: two dragged points close together must not make the solve explode
    alpha = np.linalg.solve(k[fixed] + 1e-3 * np.eye(int(fixed.sum())), r)
    return shape + k @ alpha


def _weighted_similarity(src: np.ndarray, dst: np.ndarray, w: np.ndarray):
    """Least-squares similarity (complex ``z``, translation ``t``) taking ``src`` to ``dst``."""
    w = w / w.sum()
    a = src[:, 0] + 1j * src[:, 1]
    b = dst[:, 0] + 1j * dst[:, 1]
    ca, cb = (w * a).sum(), (w * b).sum()
    a0, b0 = a - ca, b - cb
    den = (w * np.abs(a0) ** 2).sum()
    z = (w * np.conj(a0) * b0).sum() / den if den > 0 else 1.0 + 0j
    return z, cb - z * ca


def complete_shape(predicted: np.ndarray, fixed: np.ndarray, model: ShapeModel | None = None,
                   soft: float = SOFT, prior: float = PRIOR, iters: int = 3, rigid_soft: float | None = None,
                   original: np.ndarray | None = None, spread: float | None = None) -> np.ndarray:
    """Re-predict the untouched points of a frame from its dragged ones.

    Parameters
    ----------
    predicted : (n, 2) ndarray
        The points as the user sees them: dragged points at their new place, the others
        where the prediction put them.
    fixed : (n,) bool ndarray
        Which points the user has placed (kept exactly).
    model : ShapeModel, optional
        The subject's shape model; None: the prediction's own shape (similarity only).
    soft : float
        Weight of an untouched point's current place.
    prior : float
        Weight of the shape prior.
    rigid_soft : float, optional
        Weight of an untouched point in the pose step (default :data:`RIGID_SOFT`).
    original : (n, 2) ndarray, optional
        The prediction before any drag: without a model, its shape is what the
        similarity places (default ``predicted``).
    spread : float, optional
        Width of the local spread of the dragged points' offsets (RMS face radii; 0: none;
        default :data:`SPREAD` with a model, :data:`SPREAD_NO_MODEL` without).

    Returns
    -------
    (n, 2) ndarray
        Dragged points unchanged, the others completed.
    """
    x = np.asarray(predicted, dtype=np.float64)
    fixed = np.asarray(fixed, bool)
    if not fixed.any():
        return x.copy()
    w = np.where(fixed, 1.0, soft)
    # The pose (similarity) listens less to the untouched points than the shape does: a
    # prediction that is off as a whole is put right by two drags.
    w_rigid = np.where(fixed, 1.0, RIGID_SOFT if rigid_soft is None else rigid_soft)
    n = len(x)
    no_model = model is None or model.n_modes == 0
    if spread is None:
        spread = SPREAD_NO_MODEL if no_model else SPREAD
    if model is None or no_model:
        o = x if original is None else np.asarray(original, dtype=np.float64)
        mean, comps, ev = o - o.mean(0), np.zeros((0, 2 * n)), np.zeros(0)
    else:
        mean, comps, ev = model.mean, model.components, model.eigenvalues
    p = np.zeros(len(ev))
    w2 = np.repeat(w, 2)
    reg = prior / np.maximum(ev, 1e-9) if len(ev) else ev
    shape = mean
    for _ in range(iters):
        z, t = _weighted_similarity(shape, x, w_rigid)
        if len(ev):
            # the image points in the model frame: inverse similarity
            c = x[:, 0] + 1j * x[:, 1]
            y = (c - t) / z
            yv = np.stack([y.real, y.imag], 1).ravel() - mean.ravel()
            # the prior is on p in the model frame; the data term there is scaled by |z|^2
            a = (comps * w2) @ comps.T * abs(z) ** 2 + np.diag(reg)
            p = np.linalg.solve(a, (comps * w2) @ yv * abs(z) ** 2)
            shape = mean + (p @ comps).reshape(n, 2)
    z, t = _weighted_similarity(shape, x, w_rigid)
    s = shape[:, 0] + 1j * shape[:, 1]
    out = z * s + t
    res = _spread(np.stack([out.real, out.imag], 1), x, fixed, spread)
    res[fixed] = x[fixed]
    return res


def completion_model(shapes: np.ndarray, generic: float | None = None) -> ShapeModel | None:
    """A subject's shape model for completion (None: the completion is a similarity).

    With :data:`GENERIC_UNTIL` annotations or more: a PCA of them (99.5 % of the
    variance, at most one mode fewer than shapes).  With 1 to ``GENERIC_UNTIL - 1``, the
    few shapes say little of how this face moves (a turn of the head, a mouth opening):
    the model is then their mean varying as they do plus as faces in general do (the
    deviations of dlib's 43 faces, :mod:`aamcore.model.generic_modes`, shrunk by
    ``generic``, default :data:`GENERIC_SHRINK`: one person's pose and expression vary
    less than 43 people's faces).  None with no annotation (the similarity and the spread
    do better on a mean face in a detection: d19 49 moves against 57), and with
    ``generic=0`` and fewer than 3.
    """
    shapes = np.asarray(shapes, dtype=np.float64).reshape(-1, 68, 2)
    shrink = GENERIC_SHRINK if generic is None else generic
    if len(shapes) >= GENERIC_UNTIL or shrink <= 0 or not len(shapes):
        if len(shapes) < 3:
            return None
        return build_shape_model(shapes, variance=0.995, max_modes=len(shapes) - 1)
    mean = subject_mean(shapes)
    # the generic deviations turned into the subject mean's frame (both: unit radius, centred)
    z, _ = _weighted_similarity(GENERIC_MEAN_SHAPE, mean, np.ones(68))
    z = z / abs(z)
    g = GENERIC_DEVIATIONS.reshape(len(GENERIC_DEVIATIONS), 68, 2)
    gc = z * (g[..., 0] + 1j * g[..., 1])
    rows = [shrink * np.stack([gc.real, gc.imag], 2).reshape(len(g), -1)]
    own = np.array([apply_similarity(s, align_similarity(s, mean)) for s in shapes])
    rows.append((own - mean).reshape(len(own), -1))
    d = np.concatenate(rows)
    sb = similarity_basis(mean)
    d = d - (d @ sb.T) @ sb
    _, sv, vt = np.linalg.svd(d, full_matrices=False)
    ev = sv**2 / (GENERIC_FACES + len(shapes) - 1)
    k = max(n_components_for(ev, 0.999), 1)
    comps = vt[:k] - (vt[:k] @ sb.T) @ sb
    comps = np.linalg.qr(comps.T)[0].T
    return ShapeModel(mean=mean, components=comps, eigenvalues=ev[:k])


def simulate_corrections(predicted: np.ndarray, truth: np.ndarray, model: ShapeModel | None = None,
                         tol: float = 1.5, complete: bool = True, max_moves: int | None = None,
                         soft: float = SOFT, rigid_soft: float | None = None, spread: float | None = None):
    """The simulated annotator of ``benchmarks/annotation_effort.py``, one frame.

    Drags the point farthest from ``truth`` onto it while any point is more than
    ``tol`` px off, letting the tool complete the rest after every drag (``complete``);
    without completion every far point is moved once.

    Returns
    -------
    points : (n, 2) ndarray
        The accepted points.
    moves : int
    """
    truth = np.asarray(truth, dtype=np.float64)
    shown = np.asarray(predicted, dtype=np.float64).copy()
    if not complete:
        far = np.linalg.norm(shown - truth, axis=1) > tol
        shown[far] = truth[far]
        return shown, int(far.sum())
    base = shown.copy()
    original = shown.copy()
    fixed = np.zeros(len(shown), bool)
    moves = 0
    limit = len(shown) if max_moves is None else max_moves
    while moves < limit:
        err = np.linalg.norm(shown - truth, axis=1)
        err[fixed] = 0.0
        k = int(err.argmax())
        if err[k] <= tol:
            break
        base[k] = truth[k]
        fixed[k] = True
        moves += 1
        shown = complete_shape(base, fixed, model, soft=soft, rigid_soft=rigid_soft, original=original,
                               spread=spread)
    return shown, moves
