"""menpo LJSON landmark files, versions 1, 2 and 3.

Points on disk are ``[y, x]``, 0-based.  Written as version 3 (the structure of menpo's
``lenna.ljson``) with the groups and drawing lines of :data:`aamcore.markup.IBUG68`.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from aamcore.io.atomic import atomic_write_text
from aamcore.io.landmarks.validation import (
    N_POINTS,
    _fail,
    _finite_points,
    _load_json,
    _numbers,
    _read_bytes,
    validate_points,
)
from aamcore.markup import IBUG68

__all__ = ["read_ljson", "write_ljson"]

_LJSON_WHAT = "a menpo LJSON file with a group of 68 [y, x] points"


def _ljson_groups(path, doc):
    """(name, points-object) pairs of an LJSON document of any version."""
    if not isinstance(doc, dict):
        raise _fail(path, f"the top level is not an object; expected {_LJSON_WHAT}")
    version = doc.get("version")
    groups = doc.get("groups")
    if version == 1 or (version is None and isinstance(groups, list)):
        if not isinstance(groups, list):
            raise _fail(path, f"'groups' is not a list; expected {_LJSON_WHAT} (version 1)")
        # Version 1 splits one point cloud into labelled groups of {"point": [y, x]}.
        pts = []
        for g in groups:
            lms = g.get("landmarks") if isinstance(g, dict) else None
            if not isinstance(lms, list) or not all(isinstance(p, dict) and "point" in p for p in lms):
                raise _fail(path, f"a group is not a list of {{'point': [y, x]}}; expected {_LJSON_WHAT}")
            pts += [p["point"] for p in lms]
        return [("groups", pts)]
    if version == 2 or (version is None and "landmarks" in doc):
        lms = doc.get("landmarks")
        if not isinstance(lms, dict) or "points" not in lms:
            raise _fail(path, f"no 'landmarks.points'; expected {_LJSON_WHAT} (version 2)")
        return [("landmarks", lms["points"])]
    if version == 3 or (version is None and isinstance(groups, dict)):
        if not isinstance(groups, dict) or not groups:
            raise _fail(path, f"'groups' is not a non-empty object; expected {_LJSON_WHAT} (version 3)")
        out = []
        for name, g in groups.items():
            lms = g.get("landmarks") if isinstance(g, dict) else None
            if not isinstance(lms, dict) or "points" not in lms:
                raise _fail(path, f"group {name[:40]!r} has no 'landmarks.points'; expected {_LJSON_WHAT}")
            out.append((f"groups.{name}", lms["points"]))
        return out
    raise _fail(path, f"LJSON version {str(version)[:20]!r}; expected 1, 2 or 3")


def read_ljson(path, image_size=None, n_points=N_POINTS) -> np.ndarray:
    """Read a menpo LJSON file (versions 1-3).

    With several groups (version 3, e.g. ``LJSON`` and ``pupils`` in menpo's
    ``lenna.ljson``) the first group holding ``n_points`` points is read.

    Returns
    -------
    ndarray, shape (n_points, 2)
        ``(x, y)``, 0-based (swapped from the file's ``[y, x]``).

    Raises
    ------
    LandmarkFileError
    """
    doc = _load_json(path, _read_bytes(path), _LJSON_WHAT)
    groups = _ljson_groups(path, doc)
    sizes = []
    for name, pts in groups:
        n = len(pts) if isinstance(pts, list) else -1
        sizes.append(f"{name} ({n if n >= 0 else 'not a list'})")
        if n != n_points:
            continue
        if any(p is None or (isinstance(p, list) and None in p) for p in pts):
            raise _fail(path, f"{name} has null (missing) points; expected {n_points} [y, x] pairs")
        yx = _numbers(pts, path, f"{name}.landmarks.points", f"{n_points} [y, x] pairs")
        if yx.shape != (n_points, 2):
            raise _fail(path, f"{name} points have shape {yx.shape}; expected {n_points} [y, x] pairs")
        return validate_points(yx[:, ::-1], path, image_size, n_points)
    raise _fail(path, f"no group of {n_points} points (found {', '.join(sizes)}); expected menpo LJSON with one")


def write_ljson(path, points, group="LJSON") -> Path:
    """Write 68 points as menpo LJSON version 3 (``[y, x]``), iBUG-68 labels and lines.

    Parameters
    ----------
    path : str or Path
    points : array_like, shape (68, 2)
        ``(x, y)``, 0-based.
    group : str
        Name of the landmark group (menpo's default for a single group is ``"LJSON"``).
    """
    arr = _finite_points(path, points)
    doc = {
        "groups": {
            group: {
                "labels": [{"label": g, "mask": list(idx)} for g, idx in IBUG68.groups.items()],
                "landmarks": {
                    "connectivity": IBUG68.lines.tolist(),
                    "points": arr[:, ::-1].tolist(),
                },
            }
        },
        "version": 3,
    }
    return atomic_write_text(path, json.dumps(doc, indent=4, allow_nan=False) + "\n")
