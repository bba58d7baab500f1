"""Safe reading of ``.npz`` files: no pickle, and every member checked before use.

``np.load`` trusts a file: a member's header may claim a shape of terabytes (numpy
allocates it before reading a byte), hold an object array (a pickle), or simply the
wrong shape or NaN where the code expects numbers.  :func:`read_npz` opens the zip
itself and, for each member, reads the ``.npy`` header and checks, **before
allocating anything**:

- the member name (``<name>.npy``, letters, digits, ``_ . -``; no duplicates);
- the declared uncompressed size in the zip header (at most ``max_member_bytes``;
  the zip reader never returns more than the declared size, so that bounds the read);
- that the array's header size (shape x itemsize) matches the declared size, so a
  header claiming 7 TiB in a 1 KiB member is refused at once;
- no object dtype (``allow_pickle`` is never on);

then, given a spec of :class:`Member` entries, the dtype kind, the shape (with
named dimensions that must agree across members, e.g. ``("n", 68, 2)``) and, where
asked, that every value is finite.  Every failure is a :class:`NpzFormatError`
naming the file and the member.
"""

from __future__ import annotations

import re
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from aamcore.errors import FileFormatError

#: Default cap of one member's uncompressed size (bytes).
MAX_MEMBER_BYTES = 2 << 30
#: Default cap of the whole archive's uncompressed size (bytes).
MAX_TOTAL_BYTES = 4 << 30
MAX_MEMBERS = 10_000
_MEMBER_RE = re.compile(r"^[A-Za-z0-9_][A-Za-z0-9_.\-]*\.npy$")


class NpzFormatError(FileFormatError):
    """An ``.npz`` file, or one of its members, is not what the reader expects.

    ``member`` names the member at fault (None for the archive as a whole).
    """

    def __init__(self, path, message: str, member: str | None = None):
        self.member = member
        super().__init__(path, f"member {member!r}: {message}" if member else message)


@dataclass(frozen=True)
class Member:
    """What one member of an ``.npz`` must be.

    Attributes
    ----------
    kinds : str
        Accepted dtype kinds (``numpy.dtype.kind``): ``"f"`` float, ``"i"``/``"u"``
        integers, ``"b"`` bool, ``"U"`` text; e.g. ``"fiu"`` for any number.
    shape : tuple or None
        Each entry an int (that size), a str (a named size: the same name must have
        the same size in every member) or None (any size); None for any shape.
    finite : bool
        Every value must be finite (no NaN or infinity).
    required : bool
        The member must be present.
    """

    kinds: str = "fiub"
    shape: tuple | None = None
    finite: bool = False
    required: bool = True


def read_npz(
    path,
    spec: dict | None = None,
    *,
    allow_extra: bool = True,
    sizes: dict | None = None,
    max_member_bytes: int = MAX_MEMBER_BYTES,
    max_total_bytes: int = MAX_TOTAL_BYTES,
) -> dict:
    """Read an ``.npz`` file safely into ``{name: ndarray}``.

    Parameters
    ----------
    path : str or Path
        The file.
    spec : dict of str -> Member, optional
        What the members must be; members not in the spec are read with the
        generic checks only (or refused, with ``allow_extra=False``).
    allow_extra : bool
        Accept members the spec does not name.
    sizes : dict of str -> int, optional
        Known values of named dimensions (e.g. ``{"n": 75}`` for a clip of 75 frames).
    max_member_bytes, max_total_bytes : int
        Caps on the declared uncompressed sizes.

    Raises
    ------
    NpzFormatError
        Naming the file and member at fault.
    FileFormatError
        When the file is missing or not a zip archive (also an NpzFormatError).
    """
    path = Path(path)
    spec = dict(spec or {})
    dims = dict(sizes or {})
    try:
        zf = zipfile.ZipFile(path)
    except FileNotFoundError:
        raise NpzFormatError(path, "no such file") from None
    except IsADirectoryError:
        raise NpzFormatError(path, "is a folder, not an .npz file") from None
    except (OSError, zipfile.BadZipFile, ValueError, EOFError) as e:
        raise NpzFormatError(path, f"not an .npz archive ({type(e).__name__}: {e})") from None
    out: dict = {}
    with zf:
        infos = zf.infolist()
        if len(infos) > MAX_MEMBERS:
            raise NpzFormatError(path, f"holds {len(infos)} members (at most {MAX_MEMBERS})")
        total = 0
        for info in infos:
            if not _MEMBER_RE.match(info.filename):
                raise NpzFormatError(path, "not an array member (expected NAME.npy)", info.filename)
            name = info.filename[:-4]
            if name in out:
                raise NpzFormatError(path, "appears twice in the archive", name)
            if name not in spec and not allow_extra:
                raise NpzFormatError(path, f"unexpected member (expected {', '.join(sorted(spec))})", name)
            if info.flag_bits & 0x1:
                raise NpzFormatError(path, "is encrypted", name)
            if info.file_size > max_member_bytes:
                raise NpzFormatError(path, f"declares {_size(info.file_size)} (at most {_size(max_member_bytes)})",
                                     name)
            total += info.file_size
            if total > max_total_bytes:
                raise NpzFormatError(path, f"archive declares more than {_size(max_total_bytes)} in all")
            out[name] = _read_member(zf, info, path, name)
    for name, m in spec.items():
        if name not in out:
            if m.required:
                raise NpzFormatError(path, "missing", name)
            continue
        _check(out[name], m, path, name, dims)
    return out


def _read_member(zf: zipfile.ZipFile, info: zipfile.ZipInfo, path: Path, name: str) -> np.ndarray:
    fmt = np.lib.format
    try:
        with zf.open(info) as f:
            version = fmt.read_magic(f)
            if version == (1, 0):
                shape, fortran, dtype = fmt.read_array_header_1_0(f)
            elif version in ((2, 0), (3, 0)):
                shape, fortran, dtype = fmt.read_array_header_2_0(f)
            else:  # pragma: no cover - read_magic accepts only these today
                raise ValueError(f"unknown .npy version {version}")
            header_len = f.tell()
            if dtype.hasobject:
                raise NpzFormatError(path, "holds Python objects (a pickle); refused", name)
            if any(int(d) < 0 for d in shape):
                raise NpzFormatError(path, f"negative size in shape {shape}", name)
            count = 1
            for d in shape:
                count *= int(d)
            nbytes = count * dtype.itemsize
            if nbytes != info.file_size - header_len:
                raise NpzFormatError(
                    path,
                    f"header claims shape {shape} of {dtype} ({_size(nbytes)}) but the member holds "
                    f"{_size(max(info.file_size - header_len, 0))}; damaged or crafted file",
                    name,
                )
            data = f.read(nbytes)
    except NpzFormatError:
        raise
    except (OSError, ValueError, EOFError, zipfile.BadZipFile, NotImplementedError, RuntimeError) as e:
        raise NpzFormatError(path, f"not a readable array ({type(e).__name__}: {e})", name) from None
    if len(data) != nbytes:
        raise NpzFormatError(path, f"truncated ({len(data)} of {nbytes} bytes)", name)
    arr = np.frombuffer(data, dtype=dtype, count=count)
    # order="K": keep the file's memory layout, as np.load does.  A plain .copy() turned
    # every Fortran-ordered member (a model's PCA components) into C order: equal values,
    # but BLAS then sums in another order and fits after a load differed by ~1e-6 px.
    return arr.reshape(shape, order="F" if fortran else "C").copy(order="K")


def _check(arr: np.ndarray, m: Member, path: Path, name: str, dims: dict) -> None:
    if arr.dtype.kind not in m.kinds:
        raise NpzFormatError(path, f"has dtype {arr.dtype}, expected {_kinds(m.kinds)}", name)
    if m.shape is not None:
        want = _shape_text(m.shape, dims)
        if arr.ndim != len(m.shape):
            raise NpzFormatError(path, f"has shape {arr.shape}, expected {want}", name)
        for got, exp in zip(arr.shape, m.shape, strict=True):
            if exp is None:
                continue
            if isinstance(exp, str):
                if exp in dims and dims[exp] != got:
                    raise NpzFormatError(path, f"has shape {arr.shape}, expected {want}", name)
                dims.setdefault(exp, got)
            elif got != exp:
                raise NpzFormatError(path, f"has shape {arr.shape}, expected {want}", name)
    if m.finite and arr.dtype.kind in "fc" and arr.size and not np.isfinite(arr).all():
        bad = int(np.size(arr) - np.count_nonzero(np.isfinite(arr)))
        raise NpzFormatError(path, f"holds {bad} non-finite values (NaN or infinity)", name)


def _shape_text(shape: tuple, dims: dict) -> str:
    parts = [str(dims.get(d, d)) if isinstance(d, str) else ("any" if d is None else str(d)) for d in shape]
    return "(" + ", ".join(parts) + ("," if len(parts) == 1 else "") + ")"


def _kinds(kinds: str) -> str:
    names = {"f": "float", "i": "integer", "u": "unsigned integer", "b": "bool", "U": "text", "c": "complex"}
    return " or ".join(names.get(k, k) for k in kinds)


def _size(size: int) -> str:
    n = float(size)
    for unit in ("B", "KiB", "MiB", "GiB", "TiB", "PiB"):
        if n < 1024 or unit == "PiB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1024
    return f"{n} B"  # pragma: no cover


# ----------------------------------------------------------------------------- specs
#: A clip's reference landmarks (``reference/<subject>/<clip>.npz``): NaN = no landmarks.
REFERENCE_SPEC = {"points": Member("f", ("n", 68, 2))}

#: A clip's track (``tracks/<subject>/<clip>.npz``, :class:`aamcore.tracking.Track`).
TRACK_SPEC = {
    "points": Member("f", ("n", 68, 2)),
    "u": Member("f", ("n", None)),
    "l": Member("f", ("n", None)),
    "t": Member("f", ("n", None)),
    "p": Member("f", ("n", None)),
    "sim_full": Member("f", ("n", 4)),
    "sim_upper": Member("f", ("n", 4)),
    "sim_lower": Member("f", ("n", 4)),
    "fit_error": Member("f", ("n",)),
    "lost": Member("biu", ("n",)),
    "annotated": Member("biu", ("n",)),
    "algorithm": Member("U", ()),
    "score": Member("f", ("n",), required=False),
}
