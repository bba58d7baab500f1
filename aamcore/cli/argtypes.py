"""argparse types of the numeric options: a bad number is a one-line usage error
before anything runs (``accept --auto --max 0`` once deleted every automatic pair,
``candidates --delta nan`` was accepted)."""

from __future__ import annotations

import argparse
import math


def bounded_int(lo: int, hi: int | None = None):
    """An argparse type: a whole number in ``[lo, hi]`` (``hi`` None: no upper bound).

    Parameters
    ----------
    lo : int
        Smallest value accepted.
    hi : int, optional
        Largest value accepted.

    Returns
    -------
    callable
        ``type(text) -> int``, raising ``argparse.ArgumentTypeError`` with a one-line reason.
    """

    def parse(text: str) -> int:
        try:
            n = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
        if n < lo:
            raise argparse.ArgumentTypeError(f"{text} is below {lo}")
        if hi is not None and n > hi:
            raise argparse.ArgumentTypeError(f"{text} is above {hi}")
        return n

    parse.__name__ = "whole number"  # argparse names the type in some messages
    return parse


#: A whole number >= 1 (``--max``, ``--top``).
positive_int = bounded_int(1)


def finite_float(text: str) -> float:
    """argparse type: a finite number (``--delta``; NaN and infinity refused)."""
    try:
        x = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not math.isfinite(x):
        raise argparse.ArgumentTypeError(f"{text} is not finite")
    return x
