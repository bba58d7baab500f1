"""Figures of ``aamcore evaluate --plots``: mapping matrices (the paper's Fig. 7a-b) and
leave-one-out errors per method (Fig. 5).

Drawn with matplotlib's object API on the Agg canvas (no pyplot, no GUI backend), so
the library stays headless.  matplotlib is the optional ``plots`` extra
(``pip install 'aam-curator[plots]'``): it is imported only when a figure is drawn,
and :func:`require_matplotlib` says in one line what to install when it is missing.
"""

from __future__ import annotations

import importlib.util
import io
from pathlib import Path

import numpy as np

from aamcore.errors import AamError
from aamcore.io.atomic import atomic_write_bytes


def require_matplotlib() -> None:
    """Raise a one-line :class:`~aamcore.errors.AamError` when matplotlib is missing.

    matplotlib is the ``plots`` extra, not a dependency of the core library, so
    callers check before doing the work whose figures they want.
    """
    if importlib.util.find_spec("matplotlib") is None:
        raise AamError("figures need matplotlib, which is not installed: pip install 'aam-curator[plots]'")


def _figure(w, h):
    require_matplotlib()
    from matplotlib.figure import Figure

    return Figure(figsize=(w, h), dpi=110, layout="constrained")


def _save(fig, path: Path) -> Path:
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    return atomic_write_bytes(path, buf.getvalue())


def mapping_matrices(matrices: dict, title: str, path) -> Path:
    """Heat maps of one method's mapping matrices.

    Parameters
    ----------
    matrices : dict of str to (b, a) ndarray
        E.g. ``{"upper": W_u, "lower": W_l, "texture": W_t}``.
    title : str
    path : path of the PNG
    """
    fig = _figure(4.2 * len(matrices), 4.0)
    axes = fig.subplots(1, len(matrices), squeeze=False)[0]
    for ax, (name, W) in zip(axes, matrices.items(), strict=True):
        W = np.asarray(W, dtype=float)
        lim = float(np.nanmax(np.abs(W))) or 1.0
        im = ax.imshow(W.T, cmap="RdBu_r", vmin=-lim, vmax=lim, aspect="auto", interpolation="nearest")
        ax.set_title(f"{name}: {W.shape[1]} source x {W.shape[0]} target")
        ax.set_xlabel("target parameter")
        ax.set_ylabel("source parameter")
        fig.colorbar(im, ax=ax, shrink=0.8)
    fig.suptitle(title)
    return _save(fig, Path(path))


def loo_errors(mapping: dict, path) -> Path:
    """Bar charts of leave-one-out shape and texture RMSE per method (``evaluate``'s ``mapping``)."""
    names = list(mapping)
    fig = _figure(8.5, 3.6)
    axes = fig.subplots(1, 2)
    colours = ["#888888" if n == "mean" else "#3b6fb6" for n in names]
    for ax, key, unit in ((axes[0], "shape_rmse", "pixels"), (axes[1], "texture_rmse", "grey levels (0-255)")):
        vals = [mapping[n][key] for n in names]
        ax.bar(names, vals, color=colours)
        for k, v in enumerate(vals):
            ax.text(k, v, f"{v:.2f}", ha="center", va="bottom", fontsize=8)
        ax.set_title(f"leave-one-out {key.split('_')[0]} RMSE")
        ax.set_ylabel(unit)
    return _save(fig, Path(path))


def dynamics(series: dict, title: str, path) -> Path:
    """Temporal dynamics of source and result (Fig. 8b): one panel per signal."""
    src, res = series["source"], series["result"]
    fig = _figure(8.0, 6.0)
    axes = fig.subplots(len(src), 1, sharex=True, squeeze=False)[:, 0]
    for ax, name in zip(axes, src, strict=True):
        ax.plot(src[name], label="source", color="#c0392b")
        ax.plot(res[name], label="result", color="#2471a3")
        ax.set_ylabel(name)
    axes[0].legend(loc="upper right")
    axes[-1].set_xlabel("frame")
    fig.suptitle(title)
    return _save(fig, Path(path))
