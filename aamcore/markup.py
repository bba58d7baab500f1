"""Landmark markups as data: point names, groups, drawing lines and the face split.

A markup knows nothing of images or models; algorithms take the indices they
need from it (``IBUG68.upper``, ``IBUG68.lower``...), so that a second markup
could be added without touching them.  Indices are 0-based (METHOD.md §1).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class Markup:
    """A landmark markup.

    Attributes
    ----------
    name : str
        Short identifier, e.g. ``"ibug68"``.
    groups : dict of str to tuple of int
        Named groups of point indices, in drawing order.
    closed : frozenset of str
        Groups whose outline is a closed loop (eyes, lips).
    upper, lower : ndarray of int
        Point indices of the upper-face and lower-face shape models.
    shared : ndarray of int
        Points in both ``upper`` and ``lower``; they join the two halves.
    extra_lines : tuple of (int, int)
        Drawing lines that join groups (e.g. nose bridge to nose base).
    """

    name: str
    groups: dict
    closed: frozenset
    upper: np.ndarray
    lower: np.ndarray
    shared: np.ndarray
    extra_lines: tuple = ()
    _names: tuple = field(default=(), repr=False)

    @property
    def n_points(self) -> int:
        """Number of points."""
        return sum(len(v) for v in self.groups.values())

    @property
    def point_names(self) -> tuple:
        """One human-readable name per point, e.g. ``"left_eye 2"``."""
        return self._names

    def group_of(self, index: int) -> str:
        """Name of the group that holds point ``index``."""
        for g, idx in self.groups.items():
            if index in idx:
                return g
        raise IndexError(f"point {index} is not in markup {self.name}")

    @property
    def lines(self) -> np.ndarray:
        """(L, 2) int array of the point pairs to draw as lines."""
        pairs = []
        for g, idx in self.groups.items():
            pairs += list(zip(idx[:-1], idx[1:], strict=True))
            if g in self.closed:
                pairs.append((idx[-1], idx[0]))
        pairs += list(self.extra_lines)
        return np.asarray(pairs, dtype=int)

    def number(self, index: int) -> int:
        """The number people use for point ``index`` (0-based in arrays): the iBUG scheme's
        figure and the ``.pts`` files count points from 1, so ``number(36) == 37``."""
        return int(index) + 1

    def label(self, index: int) -> str:
        """``"37 right_eye 1 (upper)"``: a point's number (:meth:`number`), name and face part."""
        return f"{self.number(index)} {self.point_names[index]} ({self.region(index)})"

    def region(self, index: int) -> str:
        """``"shared"``, ``"upper"`` or ``"lower"``: the face part of a point (Fig. 1)."""
        if index in self.shared:
            return "shared"
        if index in self.upper:
            return "upper"
        return "lower"


def _ibug68() -> Markup:
    def r(a, b):  # inclusive ranges, as the iBUG docs write them
        return tuple(range(a, b + 1))

    groups = {
        "jaw": r(0, 16),
        "right_brow": r(17, 21),
        "left_brow": r(22, 26),
        "nose_bridge": r(27, 30),
        "nose_base": r(31, 35),
        "right_eye": r(36, 41),
        "left_eye": r(42, 47),
        "outer_lips": r(48, 59),
        "inner_lips": r(60, 67),
    }
    names = []
    for g, idx in groups.items():
        names += [f"{g} {k + 1}" for k in range(len(idx))]
    upper = np.array(r(0, 2) + r(14, 16) + r(17, 26) + r(27, 35) + r(36, 47))
    lower = np.array(r(3, 13) + (31, 33, 35) + r(48, 67))
    shared = np.array([31, 33, 35])
    return Markup(
        name="ibug68",
        groups=groups,
        closed=frozenset({"right_eye", "left_eye", "outer_lips", "inner_lips"}),
        upper=upper,
        lower=lower,
        shared=shared,
        extra_lines=((30, 33),),
        _names=tuple(names),
    )


#: The iBUG 68-point markup (300-W), 0-based.
IBUG68 = _ibug68()

assert len(IBUG68.upper) == 37 and len(IBUG68.lower) == 34 and IBUG68.n_points == 68
