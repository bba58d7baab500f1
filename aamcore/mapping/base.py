"""The mapping protocol: :class:`Regressor`, the registry of methods, shared checks.

One interface for every method (METHOD.md §5, §7; paper §3)::

    reg = make_regressor("sparse").fit(X, Y)     # X (M, a) source, Y (M, b) target
    Y_hat = reg.predict(X_new)                    # (K, b)
    reg.matrices()["W"]                           # (b, a), for display
    reg.save("lower.sparse.npz"); Regressor.load("lower.sparse.npz")

The methods live in their own modules and register themselves by their ``method``
name: :mod:`~aamcore.mapping.theobald` (``theobald``: no pairs; W = B_t^T A B_s),
:mod:`~aamcore.mapping.linear` (``ridge`` Eq. 2-3, ``sparse`` Eq. 5, ``mean``) and
:mod:`~aamcore.mapping.gp` (``gp``, ``convolution_gp``, ``independent_gp``); importing
:mod:`aamcore.mapping` imports all of them.  :mod:`~aamcore.mapping.evaluation` holds
leave-one-out.  See docs/MAPPING.md for the objectives and the GP covariance.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Self

import numpy as np

from aamcore.errors import AamError, ModelError
from aamcore.io.atomic import atomic_save_npz
from aamcore.io.npz import NpzFormatError, read_npz

__all__ = ["METHODS", "PARTS", "MIN_PAIRS", "Regressor", "make_regressor", "load_regressor", "resolve_method",
           "frame_groups"]

# The file-format tag every mapping file carries: a name on disk, not this module's path,
# so it stays when the code moves.
FORMAT = "aamcore.mapping.base"
VERSION = 1
MIN_PAIRS = 3
#: The three parameter sets a mapping maps, and the FrameParams field of each.
PARTS = {"upper": "u", "lower": "l", "texture": "t"}
#: Methods :func:`make_regressor` knows.
METHODS = ("theobald", "ridge", "sparse", "gp", "convolution_gp", "independent_gp", "mean")

# method name -> class; each concrete Regressor adds itself (Regressor.__init_subclass__).
_CLASSES: dict[str, type[Regressor]] = {}


# ----------------------------------------------------------------------------- checks
def _as_matrix(a, name: str) -> np.ndarray:
    try:
        a = np.asarray(a, dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise ModelError(f"{name} is not a numeric array: {e}") from None
    if a.ndim != 2:
        raise ModelError(f"{name} must be a 2-D array (rows = pairs), got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        bad = np.unique(np.nonzero(~np.isfinite(a))[0])[:5].tolist()
        raise ModelError(f"{name} holds NaN or infinite values (rows {bad}...)")
    return a


def _check_pairs(X, Y) -> tuple[np.ndarray, np.ndarray]:
    X, Y = _as_matrix(X, "X (source parameters)"), _as_matrix(Y, "Y (target parameters)")
    if len(X) != len(Y):
        raise ModelError(f"X has {len(X)} rows but Y has {len(Y)}: one row per pair in both")
    if len(X) < MIN_PAIRS:
        raise ModelError(f"{len(X)} correspondence pairs: at least {MIN_PAIRS} are needed to learn a mapping")
    if X.shape[1] == 0 or Y.shape[1] == 0:
        raise ModelError(f"X and Y need at least one column, got {X.shape} and {Y.shape}")
    return X, Y


# ----------------------------------------------------------------------------- base
class Regressor:
    """A mapping from source parameters (a,) to target parameters (b,).

    Subclasses set ``method`` and implement ``fit``, ``predict``, ``matrices``,
    ``_arrays`` and ``_from``.  ``n_in`` / ``n_out`` are a and b once fitted.
    """

    method = ""

    def __init__(self):
        # Sizes a and b: ints once fitted, None before (checked by _check_fitted_input).
        self.n_in: Any = None
        self.n_out: Any = None

    def __init_subclass__(cls, **kwargs):
        super().__init_subclass__(**kwargs)
        # The method modules import this one, so they register here rather than this
        # module importing them; abstract bases (no method name) stay out.
        if cls.method:
            _CLASSES[cls.method] = cls

    # -- interface
    def fit(self, X, Y, groups=None) -> Self:
        """Learn the mapping from pairs (rows of X and Y); returns self."""
        raise NotImplementedError

    def predict(self, X) -> np.ndarray:
        """Map source parameters (K, a) to target parameters (K, b)."""
        raise NotImplementedError

    def matrices(self) -> dict:
        """Learnt matrices for display, e.g. ``{"W": (b, a)}``."""
        raise NotImplementedError

    # -- helpers
    def _check_fitted_input(self, X) -> np.ndarray:
        if self.n_in is None:
            raise ModelError(f"the {self.method} mapping has not been fitted")
        X = np.asarray(X, dtype=np.float64)
        if X.ndim == 1:
            X = X[None, :]
        X = _as_matrix(X, "X (source parameters)")
        if X.shape[1] != self.n_in:
            raise ModelError(f"the {self.method} mapping takes {self.n_in} source parameters, got {X.shape[1]}")
        return X

    # -- persistence
    def to_arrays(self) -> dict:
        """All state as named arrays (what :meth:`save` writes)."""
        if self.n_in is None:
            raise ModelError(f"the {self.method} mapping has not been fitted; nothing to save")
        arrays = {"format": np.array(FORMAT), "version": np.array(VERSION),
                  "method": np.array(self.method), "n_in": np.array(self.n_in),
                  "n_out": np.array(self.n_out)}
        arrays.update(self._arrays())
        return arrays

    @staticmethod
    def from_arrays(arrays, where: str = "<arrays>") -> Regressor:
        """Rebuild a regressor from :meth:`to_arrays` output (or a loaded .npz)."""
        try:
            if str(arrays["format"]) != FORMAT:
                raise ModelError(f"{where}: not a mapping file (format {str(arrays['format'])!r})")
            version = int(arrays["version"])
            if version > VERSION:
                raise ModelError(f"{where}: mapping file version {version} is newer than this program ({VERSION})")
            method = str(arrays["method"])
            if method not in _CLASSES:
                raise ModelError(f"{where}: unknown mapping method {method!r}")
            reg = _CLASSES[method]._from(arrays)
            reg.n_in, reg.n_out = int(arrays["n_in"]), int(arrays["n_out"])
        except AamError:
            raise
        except (KeyError, ValueError, TypeError, IndexError) as e:
            raise ModelError(f"{where}: corrupt mapping file ({type(e).__name__}: {e})") from None
        return reg

    def save(self, path) -> Path:
        """Write the mapping to a versioned ``.npz`` file atomically."""
        return atomic_save_npz(path, **self.to_arrays())

    @staticmethod
    def load(path) -> Regressor:
        """Read a mapping written by :meth:`save`; bad files raise ModelError."""
        return load_regressor(path)

    def _arrays(self) -> dict:
        raise NotImplementedError

    @classmethod
    def _from(cls, arrays) -> Regressor:
        raise NotImplementedError


def load_regressor(path) -> Regressor:
    """Read a mapping file written by :meth:`Regressor.save`."""
    path = Path(path)
    if not path.is_file():
        raise ModelError(f"{path}: mapping file not found")
    try:
        # The one safe reader: no pickle, member sizes checked before allocating.
        arrays = read_npz(path)
    except NpzFormatError as e:
        raise ModelError(f"{path}: cannot read mapping file ({e.reason})") from None
    return Regressor.from_arrays(arrays, where=str(path))


# ----------------------------------------------------------------------------- registry
def make_regressor(method: str, **options) -> Regressor:
    """A new, unfitted regressor.

    Parameters
    ----------
    method : {"theobald", "ridge", "sparse", "gp", "independent_gp", "mean"}
    **options
        ``ridge`` / ``sparse``: ``lam`` (fixed lambda in the paper's units; default
        None = cross-validate), ``n_splits``.  ``gp``: ``n_latent``, ``restarts``,
        ``max_iter``, ``init``, ``seed``, ``max_joint``.  ``theobald``: ``W``.
        ``independent_gp``: ``restarts``, ``seed``.
    """
    if method not in _CLASSES:
        raise ModelError(f"unknown mapping method {method!r}; choose one of {', '.join(METHODS)}")
    try:
        return _CLASSES[method](**options)
    except TypeError as e:
        raise ModelError(f"bad option for the {method} mapping: {e}") from None


def resolve_method(method: str, part: str, gp_texture: bool = False) -> str:
    """The method actually used for one parameter set (METHOD.md §5).

    The paper learns ``gp`` for shape only (§5.1): for ``part == "texture"`` a
    ``gp`` request falls back to ``sparse`` unless ``gp_texture`` is True.
    ``part`` is one of "upper", "lower", "texture".
    """
    if part not in ("upper", "lower", "texture"):
        raise ModelError(f"unknown parameter set {part!r}: upper, lower or texture")
    if method == "gp" and part == "texture" and not gp_texture:
        return "sparse"
    return method


# ----------------------------------------------------------------------------- frame ids
def _id_codes(ids, what: str):
    try:
        clips = [str(c) for c, _ in ids]
        index = np.array([int(i) for _, i in ids])
    except (TypeError, ValueError) as e:
        raise ModelError(f"{what} must be (clip, index) pairs: {e}") from None
    _, code = np.unique(clips, return_inverse=True)
    return code, index


def frame_groups(frame_ids, what: str = "frame ids") -> np.ndarray:
    """Cross-validation group codes of frames: equal for equal ``(clip, index)``.

    The codes are dense integers in the order of the sorted ids, so they are the
    same in every process.  (The built-in hash of a frame id is not: Python salts string
    hashes per process, and GroupKFold breaks ties between groups of equal size by
    their code, so salted codes moved the folds and the chosen lambdas.)

    Parameters
    ----------
    frame_ids : sequence of (clip, index)
    what : str
        Named in the error message.

    Returns
    -------
    (M,) ndarray of int
    """
    clip, index = _id_codes(frame_ids, what)
    if not len(index):
        return np.zeros(0, dtype=np.int64)
    _, code = np.unique(np.column_stack([clip, index]), axis=0, return_inverse=True)
    return code.reshape(-1).astype(np.int64)
