"""Where the synthesised halves go (METHOD.md §6.2): the lower face's scale relative to the
upper face, and the rigid fit that joins the lower face to the upper face's shared points.

:class:`~aamcore.transfer.synthesis.Transfer` uses these to place the mapped shape in the
scene; docs/TRANSFER.md gives the formulas.
"""

from __future__ import annotations

import numpy as np

from aamcore.markup import IBUG68
from aamcore.model.aam import AAM, FrameParams
from aamcore.model.shape import rotation

__all__ = ["FACTOR_RANGE", "lower_ratio", "lower_ratios", "lower_factor", "rigid_align"]

#: Default range the source's lower-face factor is clipped to: a diverged fit must not
#: blow the jaw up (speech stays well inside it: GRID s1 spans 0.96-1.06 over all 8 clips).
FACTOR_RANGE = (0.75, 1.33)


def lower_ratio(sim_upper, sim_lower) -> float:
    """Lower-face scale relative to the upper face of one frame: ``s_lower / s_upper``.

    The scales come from each subset's global similarity ``(scale, rotation, tx, ty)``.  The
    upper face is nearly rigid, so dividing by its scale removes the head's distance to the
    camera and leaves the elongation of the lower face (jaw drop, lip motion).
    """
    return float(sim_lower[0]) / float(sim_upper[0])


def lower_ratios(aam: AAM, shapes) -> np.ndarray:
    """:func:`lower_ratio` of each of ``(N, 68, 2)`` landmark sets under ``aam``'s models.

    The mean over a subject's training frames is the ``rbar`` :class:`Transfer` needs
    (kept in the model as ``aam.lower_ratio_mean`` when it is built).
    """
    shapes = np.asarray(shapes, dtype=np.float64).reshape(-1, IBUG68.n_points, 2)
    out = np.empty(len(shapes))
    for i, s in enumerate(shapes):  # 2 Procrustes fits per frame, no pixels involved
        _, su = aam.upper.project(s[aam.upper_index])
        _, sl = aam.lower.project(s[aam.lower_index])
        out[i] = lower_ratio(su, sl)
    return out


def lower_factor(params: FrameParams, source_ratio_mean: float, limits=FACTOR_RANGE) -> float:
    """The source's lower-face scale factor relative to its model.

    ``f = (s_lower / s_upper) / rbar_s``, where ``rbar_s`` is the mean ratio over the
    source's training frames: 1 for a typical frame, above 1 when speech elongates the lower
    face.  Clipped to ``limits`` (None: not clipped).
    """
    f = lower_ratio(params.sim_upper, params.sim_lower) / float(source_ratio_mean)
    if limits is not None:
        f = float(np.clip(f, *limits))
    return f


def rigid_align(source: np.ndarray, target: np.ndarray) -> np.ndarray:
    """Least-squares rotation + translation (unit scale) mapping ``source`` onto ``target``.

    Returns ``(1, rotation, tx, ty)``, a similarity for :func:`aamcore.model.shape.apply_similarity`.
    """
    mu_s, mu_t = source.mean(0), target.mean(0)
    a, b = source - mu_s, target - mu_t
    # Complex form: the best rotation is the argument of sum(conj(a) b) (Kabsch in 2-D).
    z = np.vdot(a[:, 0] + 1j * a[:, 1], b[:, 0] + 1j * b[:, 1])
    ang = float(np.angle(z))
    t = mu_t - rotation(ang) @ mu_s
    return np.array([1.0, ang, t[0], t[1]])
