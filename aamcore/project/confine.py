"""Confinement: every name a project uses, and every path it resolves, stays inside it.

A project folder may come from someone else.  Its manifest names subjects, clips
and clip files, and those names become paths (``tracks/<subject>/<clip>.npz``...).
Two rules keep every read and write inside the project folder:

- **one name rule** for subjects, clips and mapping methods (:func:`check_name`): a
  letter or digit, then letters, digits, ``_``, ``-`` or ``.``, at most
  :data:`MAX_NAME` characters.  No ``/``, no ``..``, no NUL, nothing absolute;
- **every resolved path is checked** (:func:`inside`): symlinks and ``..`` resolved,
  the result must lie under the project root's resolved path.  The one exception is
  a clip file recorded as *linked* (``add-clip --link``): its symlink, inside
  ``clips/``, may point anywhere, and such a file is only ever read.
"""

from __future__ import annotations

import os
import re
from pathlib import Path, PurePosixPath

from aamcore.errors import ProjectError

#: Longest subject, clip or method name: leaves room for ``.<name>.npz.<random>.aamtmp``
#: within the 255-byte file-name limit of common file systems.
MAX_NAME = 100
_NAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]*$")
NAME_RULE = f"a letter or digit, then letters, digits, '_', '-' or '.' (at most {MAX_NAME} characters)"


class UnsafePathError(ProjectError):
    """A path the project would read or write lies outside the project folder."""


def is_valid_name(name) -> bool:
    """Whether ``name`` follows the one name rule of subjects, clips and methods."""
    return (
        isinstance(name, str)
        and 0 < len(name) <= MAX_NAME
        and name.isascii()
        and _NAME_RE.match(name) is not None
    )


def check_name(name, what: str) -> str:
    """Return ``name`` if it follows the name rule, else raise ProjectError.

    Parameters
    ----------
    name : str
        The name to check.
    what : str
        What it names, for the message (``"subject"``, ``"clip"``...).
    """
    if not is_valid_name(name):
        raise ProjectError(f"{what} name {_show(name)}: use {NAME_RULE}")
    return name


def check_relative_file(value) -> str:
    """A manifest's clip ``file`` entry, if it is a plain relative POSIX path.

    Refused: non-strings, empty, NUL or backslash, absolute paths, drive letters, any
    ``..`` or ``.`` component.  Returns the normalised text; raises ValueError with the
    reason otherwise (the caller names the manifest key).
    """
    if not isinstance(value, str) or not value:
        raise ValueError("expected a relative path inside the project")
    if "\x00" in value or "\\" in value:
        raise ValueError("holds a NUL or a backslash")
    p = PurePosixPath(value)
    if p.is_absolute() or re.match(r"^[A-Za-z]:", value):
        raise ValueError("is an absolute path; clip files live inside the project (clips/...)")
    if any(part in ("..", ".") for part in value.split("/")) or any(not part for part in value.split("/")):
        raise ValueError("has '..', '.' or empty components; clip files live inside the project (clips/...)")
    if len(value) > 1024 or any(len(part.encode("utf-8", "surrogatepass")) > 255 for part in p.parts):
        raise ValueError("is too long")
    return p.as_posix()


def real_root(root) -> Path:
    """The resolved project root (symlinks followed)."""
    return Path(os.path.realpath(root))


def inside(root, path, what: str, *, root_real: Path | None = None) -> Path:
    """Return ``path`` if, resolved, it lies inside ``root``; raise UnsafePathError otherwise.

    Parameters
    ----------
    root : Path
        The project folder.
    path : Path
        The path to check (absolute, or relative to the current folder).
    what : str
        What the path is, for the message (``"track"``, ``"annotation folder"``...).
    root_real : Path, optional
        ``real_root(root)`` when the caller has it already.
    """
    root_real = root_real if root_real is not None else real_root(root)
    text = os.fspath(path)
    if "\x00" in text:
        raise UnsafePathError(f"{root}: {what} path holds a NUL character")
    resolved = Path(os.path.realpath(text))
    if resolved != root_real and root_real not in resolved.parents:
        raise UnsafePathError(
            f"{root}: {what} {path} resolves to {resolved}, outside the project folder; refused"
        )
    return Path(path)


def _show(name) -> str:
    """A name for a message: repr, cut when very long."""
    text = repr(name)
    return text if len(text) <= 80 else text[:60] + f"...' ({len(name)} characters)"
