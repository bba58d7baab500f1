"""The schema of a project's ``settings`` block: types and ranges, checked on open.

A hand-edited or received ``project.json`` may hold ``"n_scales": "abc"`` or
``"reference_pixels": 1e13`` (which would make ``build`` allocate terabytes).
:func:`validate_settings` turns every such value into one clear error naming the
key, the value and what is accepted.  Keys this version does not know are kept as
they are (a newer aamcore, or another tool, may have written them).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from aamcore.errors import FileFormatError


@dataclass(frozen=True)
class _Num:
    integer: bool
    lo: float
    hi: float
    lo_open: bool = False
    allow_none: bool = False

    def check(self, value):
        if value is None and self.allow_none:
            return None
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ValueError
        if not math.isfinite(value):
            raise ValueError
        if self.integer:
            if value != int(value):
                raise ValueError
            value = int(value)
        else:
            value = float(value)
        if value < self.lo or value > self.hi or (self.lo_open and value == self.lo):
            raise ValueError
        return value

    def describe(self) -> str:
        kind = "an integer" if self.integer else "a number"
        fmt = (lambda v: str(int(v))) if self.integer else (lambda v: f"{v:g}")
        lo = f"above {fmt(self.lo)}" if self.lo_open else f"from {fmt(self.lo)}"
        return f"{kind} {lo} to {fmt(self.hi)}" + (", or null" if self.allow_none else "")


@dataclass(frozen=True)
class _Choice:
    choices: tuple

    def check(self, value):
        if value not in self.choices or not isinstance(value, str):
            raise ValueError
        return value

    def describe(self) -> str:
        return "one of " + ", ".join(repr(c) for c in self.choices)


#: Each known setting: its type and range.
SCHEMA: dict[str, _Num | _Choice] = {
    "shape_variance": _Num(False, 0.0, 1.0, lo_open=True),
    "texture_variance": _Num(False, 0.0, 1.0, lo_open=True),
    "n_scales": _Num(True, 1, 6),
    # Pixels of the texture reference frame: memory grows with it times the frames.
    "reference_pixels": _Num(True, 100, 1_000_000),
    "fit_algorithm": _Choice(("sic", "fast")),
    "top_k": _Num(True, 1, 10_000),
    "delta": _Num(False, -1.0, 1.0, allow_none=True),  # an SSIM threshold
    "auto_pairs": _Num(True, 1, 1_000_000),
    "default_method": _Choice(("theobald", "ridge", "sparse", "gp")),
    # How the result's eyes open (aamcore.transfer.synthesis.EYE_OPENING; docs/TRANSFER.md).
    "eye_opening": _Choice(("mapped", "geometric")),
}


def validate_settings(raw, path=None) -> dict:
    """Check a manifest's ``settings`` block; returns it with values normalised.

    Parameters
    ----------
    raw : dict or None
        The block as read (None or absent: no settings).
    path : Path, optional
        The manifest, for the message.

    Raises
    ------
    FileFormatError
        Naming the manifest, the key, the value and what is accepted.
    """
    if raw is None:
        return {}
    if not isinstance(raw, dict):
        raise FileFormatError(path, f"settings = {_show(raw)}: expected an object of settings "
                                    f"({', '.join(SCHEMA)})")
    out = dict(raw)
    for key, rule in SCHEMA.items():
        if key not in raw:
            continue
        try:
            out[key] = rule.check(raw[key])
        except (ValueError, TypeError, OverflowError):
            raise FileFormatError(path, f"settings.{key} = {_show(raw[key])}: expected {rule.describe()}") from None
    return out


def _show(value) -> str:
    import json

    try:
        text = json.dumps(value)
    except (TypeError, ValueError):
        text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."
