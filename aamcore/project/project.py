"""The project folder: the unit a user opens in the GUI and ``aamcore`` works on.

Layout (human-readable where small, ``.npz`` where large)::

    PROJECT/
      project.json                      manifest (schema_version, subjects, clips, settings)
      clips/<subject>/<clip>.<ext>      the videos (copied, or symlinked with link=True)
      annotations/<subject>/<clip>/<frame:05d>.pts
                                        user annotations, iBUG .pts (1-based on disk),
                                        one file per frame so other tools read them
      reference/<subject>/<clip>.npz    reference landmarks (evaluation only), NaN = none
      models/<subject>.aam.npz          the subject's AAM
      tracks/<subject>/<clip>.npz       per-frame fitted landmarks and parameters
      correspondence/ssim.npz           SSIM matrix of source x target training frames
      correspondence/pairs.json         accepted pairs
      mappings/<method>.npz             learnt mappings
      exports/                          videos and figures

Every write is atomic (see :mod:`aamcore.io.atomic`): a crash leaves the old or the
new content, never a broken file.

Safety (see ``docs/RELIABILITY.md``):

- **confinement** (:mod:`aamcore.project.confine`): every subject and clip name in the
  manifest follows one name rule, checked on every :meth:`Project.open`; every path
  method resolves its path and refuses one outside the project folder.  A clip file
  may point outside only when the manifest records it as linked (``"link": true``,
  ``add-clip --link``), and such a file is only ever read;
- **one writer at a time** (:mod:`aamcore.project.lock`): :meth:`Project.writing` holds the
  project's lock; every method here that writes takes it, and manifest updates are
  read-modify-write under it (:meth:`Project.save` merges what another process wrote
  since this one read the manifest), so no update is lost;
- **clip checksums** (:mod:`aamcore.project.integrity`): each clip's sha256 is recorded; a
  changed clip's tracks, models and exports are :meth:`Project.stale_outputs`;
- **settings** are checked against a schema (:mod:`aamcore.project.settings`), ``.npz`` files
  are read by :func:`aamcore.io.npz.read_npz`, and temporary files left by killed
  writers are removed on open.
"""

from __future__ import annotations

import copy
import json
import math
import os
import secrets
import shutil
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from aamcore.errors import AamError, FileFormatError, ProjectError
from aamcore.io.atomic import (
    atomic_copy,
    atomic_save_npz,
    atomic_write_json,
    fsync_dir,
    is_temp_name,
    remove_stale_temps,
)
from aamcore.io.landmarks.pts import read_pts, write_pts
from aamcore.io.landmarks.validation import validate_points
from aamcore.project import lock as _lock
from aamcore.project.confine import NAME_RULE, UnsafePathError, check_name, check_relative_file, inside, is_valid_name
from aamcore.project.integrity import SHA256_RE, cached_sha256, file_sha256
from aamcore.project.settings import SCHEMA as SETTINGS_SCHEMA
from aamcore.project.settings import validate_settings

__all__ = ["Clip", "Project", "ProjectError", "StaleClipError", "Subject", "UnsafePathError", "format_frame_id",
           "parse_frame_id"]


class StaleClipError(ProjectError):
    """A clip's video changed since its track, model or exports were made from it."""

#: Version of the manifest layout this code writes.
SCHEMA_VERSION = 1
MANIFEST = "project.json"
ROLES = ("source", "target")
#: Largest manifest the library reads (bytes): a project.json is a few KiB.
MAX_MANIFEST_BYTES = 64 << 20

DEFAULT_SETTINGS = {
    "shape_variance": 0.95,
    "texture_variance": 0.95,
    "n_scales": 2,
    "reference_pixels": 9000,
    "fit_algorithm": "sic",
    "top_k": 5,
    "delta": None,  # None: chosen from the data (see correspondence.default_delta)
    "auto_pairs": 100,
    "default_method": "sparse",
    # "geometric": the result's eyes open and close as the source's do, relative to each
    # one's mean (where the pairs hold few target blinks); "mapped": as the maps say.
    "eye_opening": "mapped",
}


@dataclass
class Clip:
    """One video clip of a subject, with what probing found."""

    name: str
    file: str  # relative to the project folder
    n_frames: int
    fps: float
    width: int
    height: int
    has_audio: bool
    #: The file is a symlink to a video outside the project (``--link``): only ever read.
    #: None in a manifest written before this was recorded (decided on open).
    link: bool | None = False
    #: sha256 of the video file when it was added (None: not recorded yet).
    sha256: str | None = None

    def to_json(self) -> dict:
        d = {
            "file": self.file,
            "n_frames": self.n_frames,
            "fps": self.fps,
            "width": self.width,
            "height": self.height,
            "has_audio": self.has_audio,
        }
        if self.link:  # absent: a symlink directly in clips/<subject>/ is taken as a link
            d["link"] = True
        if self.sha256 is not None:
            d["sha256"] = self.sha256
        return d

    @classmethod
    def from_json(cls, name: str, d: dict) -> Clip:
        """Read a manifest entry (ValueError / TypeError / KeyError naming the field if bad)."""
        if not isinstance(d, dict):
            raise TypeError(f"expected an object, got {type(d).__name__}")
        try:
            file = check_relative_file(d["file"])
        except ValueError as e:
            raise ValueError(f"file {_show(d.get('file'))} {e}") from None
        n_frames, fps = _int(d, "n_frames", 0, 10**8), _float(d, "fps", 0.0, 10_000.0)
        width, height = _int(d, "width", 1, 100_000), _int(d, "height", 1, 100_000)
        link = d.get("link")
        if link is not None and not isinstance(link, bool):
            raise ValueError(f"link {_show(link)}: expected true or false")
        sha = d.get("sha256")
        if sha is not None and not (isinstance(sha, str) and SHA256_RE.match(sha)):
            raise ValueError(f"sha256 {_show(sha)}: expected 64 lower-case hex digits")
        return cls(
            name=name,
            file=file,
            n_frames=n_frames,
            fps=fps,
            width=width,
            height=height,
            has_audio=bool(d.get("has_audio", False)),
            link=link,
            sha256=sha,
        )


def _show(value) -> str:
    text = repr(value)
    return text if len(text) <= 80 else text[:60] + "...'"


def _int(d: dict, key: str, lo: int, hi: int) -> int:
    v = d[key]
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v != int(v):
        raise ValueError(f"{key} {_show(v)}: expected an integer")
    if not lo <= int(v) <= hi:
        raise ValueError(f"{key} {_show(v)}: expected {lo} to {hi}")
    return int(v)


def _float(d: dict, key: str, lo: float, hi: float) -> float:
    v = d[key]
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise ValueError(f"{key} {_show(v)}: expected a number")
    if not lo < float(v) <= hi:
        raise ValueError(f"{key} {_show(v)}: expected above {lo:g} up to {hi:g}")
    return float(v)


@dataclass
class Subject:
    """A person in the project: a role, clips, and a reference frame."""

    name: str
    role: str
    clips: dict = field(default_factory=dict)  # name -> Clip, in insertion order
    reference_frame: tuple | None = None  # (clip, index)

    def to_json(self) -> dict:
        ref = None
        if self.reference_frame is not None:
            ref = {"clip": self.reference_frame[0], "index": int(self.reference_frame[1])}
        return {
            "role": self.role,
            "clips": {n: c.to_json() for n, c in self.clips.items()},
            "reference_frame": ref,
        }

    @classmethod
    def from_json(cls, name: str, d: dict, path=None) -> Subject:
        """Read a manifest entry; FileFormatError naming the manifest key and value if bad."""
        where = f"subjects.{name}"
        if not isinstance(d, dict):
            raise FileFormatError(path, f"{where}: expected an object, got {_show(d)}")
        clips_in = d.get("clips", {})
        if clips_in is None:
            clips_in = {}
        if not isinstance(clips_in, dict):
            raise FileFormatError(path, f"{where}.clips: expected an object of clips, got {_show(clips_in)}")
        clips = {}
        for n, c in clips_in.items():
            if not is_valid_name(n):
                raise FileFormatError(path, f"{where}.clips key {_show(n)}: not a valid clip name (use {NAME_RULE})")
            try:
                clips[n] = Clip.from_json(n, c)
            except (KeyError, TypeError, ValueError) as e:
                what = f"missing {e.args[0]!r}" if isinstance(e, KeyError) else str(e)
                raise FileFormatError(path, f"{where}.clips.{n}: {what}") from None
        role = d.get("role")
        if role not in ROLES:
            raise FileFormatError(path, f"{where}.role = {_show(role)}: expected source or target")
        ref = d.get("reference_frame")
        frame = None
        if ref is not None:
            try:
                rc, ri = ref["clip"], ref["index"]
                if not isinstance(rc, str) or isinstance(ri, bool) or not isinstance(ri, int):
                    raise TypeError
            except (KeyError, TypeError):
                raise FileFormatError(path, f"{where}.reference_frame = {_show(ref)}: "
                                            'expected {"clip": NAME, "index": N} or null') from None
            if rc not in clips:
                raise FileFormatError(path, f"{where}.reference_frame: clip {_show(rc)} is not a clip of "
                                            f"subject {name!r}")
            if not 0 <= ri < clips[rc].n_frames:
                raise FileFormatError(path, f"{where}.reference_frame: frame {ri} is past the end of clip "
                                            f"{rc!r} ({clips[rc].n_frames} frames)")
            frame = (rc, ri)
        return cls(name=name, role=role, clips=clips, reference_frame=frame)


def parse_frame_id(text: str) -> tuple:
    """Parse ``CLIP:INDEX`` into ``(clip, index)``.

    Raises
    ------
    AamError
        When the text is not of that form.
    """
    clip, sep, idx = str(text).rpartition(":")
    if not sep or not clip or not idx.strip().lstrip("-").isdigit():
        raise AamError(f"frame {text!r}: expected CLIP:INDEX, e.g. pripzn:12")
    return clip, int(idx)


def format_frame_id(frame_id) -> str:
    """Format ``(clip, index)`` as ``CLIP:INDEX``."""
    return f"{frame_id[0]}:{int(frame_id[1])}"


def _migrate(data: dict, path: Path) -> dict:
    """Bring a manifest of an older schema up to :data:`SCHEMA_VERSION`.

    Version 0 (the pre-release layout) kept subjects as a list of
    ``{"name", "role", "clips": [...]}`` and had no settings block.
    """
    version = data.get("schema_version", data.get("version", 0))
    if not isinstance(version, int):
        raise ProjectError(f"{path}: schema_version must be an integer, got {version!r}")
    if version > SCHEMA_VERSION:
        raise ProjectError(
            f"{path}: written by a newer aamcore (schema_version {version}, this one reads "
            f"up to {SCHEMA_VERSION}); upgrade aamcore to open it"
        )
    if version == 0:
        subjects = {}
        try:
            for s in data.get("subjects", []):
                subjects[s["name"]] = {
                    "role": s["role"],
                    "clips": {c["name"]: {k: v for k, v in c.items() if k != "name"} for c in s.get("clips", [])},
                    "reference_frame": s.get("reference_frame"),
                }
        except (KeyError, TypeError, AttributeError) as e:
            what = f"lacks {e.args[0]!r}" if isinstance(e, KeyError) else f"is malformed ({e})"
            raise FileFormatError(path, f"version-0 manifest: a subject or clip entry {what}") from None
        data = {
            "schema_version": 1,
            "name": str(data.get("name", path.parent.name)),
            "subjects": subjects,
            "settings": {},
        }
    return data


class Project:
    """A project folder.

    Open one with :meth:`Project.open` or make one with :meth:`Project.create`.
    The manifest is held in memory and written by :meth:`save`; annotations,
    tracks, models and the rest are files of their own, written as they change.
    """

    def __init__(self, root, name: str, subjects: dict, settings: dict):
        self.root = Path(root)
        self._root_real = Path(os.path.realpath(self.root))
        self.name = name
        self.subjects = subjects
        self.settings = {**DEFAULT_SETTINGS, **validate_settings(settings, self.root / MANIFEST)}
        #: The manifest as last read from or written to disk (to_json form): the base
        #: of the three-way merge in :meth:`save`.
        self._base: dict | None = None

    # ------------------------------------------------------------------ open / save
    @classmethod
    def create(cls, root, source: tuple, target: tuple, link: bool = False, progress=None) -> Project:
        """Make a new project folder.

        Parameters
        ----------
        root : str or Path
            The folder to create; it must not exist or be empty.
        source, target : (str, list of path)
            Subject name and its video files.
        link : bool
            Symlink the videos instead of copying them.
        progress : callable, optional
            ``progress(done, total)`` over the clips probed.
        """
        root = Path(root)
        if (root / MANIFEST).exists():
            raise ProjectError(f"{root}: a project already exists there")
        if root.exists() and any(root.iterdir()):
            raise ProjectError(f"{root}: folder exists and is not empty")
        (src_name, src_clips), (tgt_name, tgt_clips) = source, target
        for role, name, clips in (("source", src_name, src_clips), ("target", tgt_name, tgt_clips)):
            if not clips:
                raise ProjectError(f"{root}: the {role} {name!r} has no clip; name at least one video after its name")
        if src_name == tgt_name:
            raise ProjectError(f"source and target must be different subjects, both are {src_name!r}")
        proj = cls(root, root.name, {}, {})
        # Probe everything before writing anything: bad input changes nothing.
        plan = [(src_name, "source", c) for c in src_clips] + [(tgt_name, "target", c) for c in tgt_clips]
        for name, role in ((src_name, "source"), (tgt_name, "target")):
            proj._check_name(name, "subject")
            proj.subjects[name] = Subject(name, role)
        probed = proj._probe_clips([(s, Path(c)) for s, _, c in plan], progress)
        root.mkdir(parents=True, exist_ok=True)
        proj._root_real = Path(os.path.realpath(root))
        with proj.writing("init"):
            for (subject, path), info in zip([(s, Path(c)) for s, _, c in plan], probed, strict=True):
                proj._install_clip(subject, path, info, link)
            proj.save()
        return proj

    @classmethod
    def open(cls, root) -> Project:
        """Open an existing project folder (migrating an older manifest in memory).

        Every name and path in the manifest is checked (:mod:`aamcore.project.confine`), the
        settings too (:mod:`aamcore.project.settings`); temporary files that killed writers
        left behind are removed when no writer is at work.

        Raises
        ------
        ProjectError
            Not a project folder, or written by a newer aamcore.
        FileFormatError
            A broken manifest, naming the key and value at fault.
        """
        root = Path(root)
        path = root / MANIFEST
        if not path.is_file():
            raise ProjectError(f"{root}: not a project folder (no {MANIFEST})")
        proj = cls._from_manifest(root, _read_manifest(path))
        proj._base = proj.to_json()
        proj._remove_stale_temps()
        return proj

    @classmethod
    def _from_manifest(cls, root: Path, data: dict) -> Project:
        """A Project from a parsed (and migrated) manifest, every entry checked."""
        path = root / MANIFEST
        subjects_in = data.get("subjects")
        if not isinstance(subjects_in, dict):
            raise FileFormatError(path, f"subjects = {_show(subjects_in)}: expected an object of subjects")
        subjects = {}
        for n, s in subjects_in.items():
            if not is_valid_name(n):
                raise FileFormatError(path, f"subjects key {_show(n)}: not a valid subject name (use {NAME_RULE})")
            subjects[n] = Subject.from_json(n, s, path)
        name = data.get("name", root.name)
        if not isinstance(name, str):
            raise FileFormatError(path, f"name = {_show(name)}: expected a text")
        proj = cls(root, name, subjects, validate_settings(data.get("settings"), path))
        for s in proj.subjects.values():
            for c in s.clips.values():
                if c.link is None:  # written before links were recorded: what --link made
                    c.link = os.path.islink(root / c.file) and c.file.startswith(f"clips/{s.name}/")
        return proj

    def to_json(self) -> dict:
        """The manifest as a JSON-able dict."""
        return {
            "schema_version": SCHEMA_VERSION,
            "name": self.name,
            "subjects": {n: s.to_json() for n, s in self.subjects.items()},
            "settings": copy.deepcopy(self.settings),  # a copy: the merge base must not change with it
        }

    # ------------------------------------------------------------------ writing, locking
    def writing(self, command: str = "aamcore", timeout: float | None = None):
        """Context manager holding the project's write lock (see :mod:`aamcore.project.lock`).

        Every command that writes into the project holds it for its whole run; the
        methods of this class that write take it too (re-entrant in one thread).
        A second writer waits ``timeout`` seconds (default 5), then gets
        :class:`aamcore.project.lock.ProjectBusyError`: "project in use by PID N (command)".
        """
        return _lock.writing(self.root, command, timeout)

    def working(self, command: str = "aamcore", timeout: float | None = None):
        """Context manager for long background work (a batch) that others may write beside.

        Temporary files are not swept while it is held, but the write lock stays free
        for the editor and the other commands (see :func:`aamcore.project.lock.working`).
        """
        return _lock.working(self.root, command, timeout)

    def _disk_state(self) -> dict | None:
        """The manifest on disk now, in :meth:`to_json` form (None when unreadable)."""
        path = self.root / MANIFEST
        try:
            data = _read_manifest(path)
            return type(self)._from_manifest(self.root, data).to_json()
        except FileFormatError:
            return None
        except ProjectError as e:
            if "newer aamcore" in str(e):
                raise
            return None

    def _adopt(self, state: dict) -> None:
        fresh = type(self)._from_manifest(self.root, state)
        self.name, self.subjects, self.settings = fresh.name, fresh.subjects, fresh.settings

    def refresh(self) -> bool:
        """Take in what other processes wrote to the manifest, keeping unsaved changes here.

        Returns whether anything changed (the GUI's file watcher calls this).
        """
        disk = self._disk_state()
        if disk is None:
            return False
        mine = self.to_json()
        merged = _merge3(self._base if self._base is not None else mine, mine, disk)
        self._base = disk
        if merged != mine:
            self._adopt(merged)
            return True
        return False

    def save(self) -> None:
        """Write the manifest atomically, under the lock, merging what others wrote.

        Read-modify-write: the manifest on disk is read again, and the changes made
        here since this project was read (or last saved) are applied to it, key by key
        (three-way merge); where both changed the same value, this one's wins.  A clip
        another process added, or a reference frame it set, is never dropped.
        """
        with self.writing("save"):
            mine = self.to_json()
            disk = self._disk_state()
            merged = mine if disk is None or self._base is None else _merge3(self._base, mine, disk)
            if merged != mine:
                self._adopt(merged)
                merged = self.to_json()
            try:
                atomic_write_json(self._inside(self.root / MANIFEST, "manifest"), merged)
            except BaseException:
                # The file keeps what it had, and so does this project: a change the disk
                # refused (full) must not stay in memory for the next save of anything
                # to write behind the user's back.
                if self._base is not None:
                    self._adopt(self._base)
                raise
            self._base = merged

    def _remove_stale_temps(self) -> list:
        """Remove temporary files of killed writers and finish or roll back a killed
        :meth:`import_annotations` (only when no writer is at work)."""
        found = False
        for _folder, dirs, files in os.walk(self.root, followlinks=False):
            if any(d.endswith((STAGE_SUFFIX, OLD_SUFFIX)) for d in dirs):
                found = True
                break
            dirs[:] = [d for d in dirs if not os.path.islink(os.path.join(_folder, d))]
            if any(is_temp_name(f) for f in files):
                found = True
                break
        if not found:
            return []
        with _lock.try_writing(self.root, "open") as ok:
            if not ok or not _lock.sweep_allowed(self.root):  # a writer or a batch at work
                return []
            return self._recover_imports() + remove_stale_temps(self.root)

    def _recover_imports(self) -> list:
        """Staging folders of killed imports removed, old folders put back or removed."""
        done: list = []
        top = self.root / "annotations"
        if not top.is_dir() or top.is_symlink():
            return done
        for sub in top.iterdir():
            if not sub.is_dir() or sub.is_symlink():
                continue
            for entry in sorted(sub.iterdir()):
                name = entry.name
                if entry.is_symlink() or not entry.is_dir() or not name.startswith("."):
                    continue
                if name.endswith(OLD_SUFFIX):
                    clip = name[1:-len(OLD_SUFFIX)].rsplit(".", 1)[0]
                    final = sub / clip
                    if is_valid_name(clip) and not os.path.lexists(final):
                        os.rename(entry, final)  # killed between the renames: the import never happened
                    else:
                        shutil.rmtree(entry, ignore_errors=True)  # killed after: the new folder stands
                    done.append(entry)
                elif name.endswith(STAGE_SUFFIX):
                    shutil.rmtree(entry, ignore_errors=True)
                    done.append(entry)
        return done

    # ------------------------------------------------------------------ subjects, clips
    def _check_name(self, name: str, what: str) -> None:
        check_name(name, what)

    def _inside(self, path: Path, what: str) -> Path:
        """``path`` if it resolves inside the project folder (UnsafePathError if not)."""
        return inside(self.root, path, what, root_real=self._root_real)

    @property
    def source(self) -> str:
        """Name of the source subject."""
        return self._by_role("source")

    @property
    def target(self) -> str:
        """Name of the target subject."""
        return self._by_role("target")

    def _by_role(self, role: str) -> str:
        for s in self.subjects.values():
            if s.role == role:
                return s.name
        raise ProjectError(f"{self.root}: the project has no {role} subject")

    def subject(self, name: str) -> Subject:
        """The subject called ``name`` (ProjectError naming the choices if absent)."""
        try:
            return self.subjects[name]
        except KeyError:
            raise ProjectError(
                f"{self.root}: no subject {name!r} (subjects: {', '.join(self.subjects) or 'none'})"
            ) from None

    def clip(self, subject: str, clip: str) -> Clip:
        """The clip ``clip`` of ``subject``."""
        s = self.subject(subject)
        try:
            return s.clips[clip]
        except KeyError:
            raise ProjectError(
                f"{self.root}: subject {subject!r} has no clip {clip!r} (clips: {', '.join(s.clips) or 'none'})"
            ) from None

    def clip_names(self, subject: str) -> list:
        """Clip names of a subject, sorted by name."""
        return sorted(self.subject(subject).clips)

    def clip_path(self, subject: str, clip: str) -> Path:
        """Absolute path of a clip's video file (to read only).

        Resolved and checked inside the project, except for a linked clip (``--link``):
        then its symlink must lie inside the project and may point anywhere.
        """
        c = self.clip(subject, clip)
        p = self.root / check_relative_file(c.file)
        if c.link:
            self._inside(p.parent, f"folder of linked clip {subject}/{clip}")
            return p
        return self._inside(p, f"clip file of {subject}/{clip} (not recorded as linked)")

    def _probe_clips(self, items, progress=None) -> list:
        from aamcore.errors import VideoError
        from aamcore.io.video.reader import probe

        seen = {}
        infos = []
        for k, (subject, path) in enumerate(items):
            name = path.stem
            self._check_name(name, "clip")
            if name in self.subject(subject).clips or (subject, name) in seen:
                raise ProjectError(f"{path}: subject {subject!r} already has a clip named {name!r}")
            seen[(subject, name)] = True
            if not path.is_file():
                raise ProjectError(f"{path}: no such video file")
            try:
                infos.append(probe(path))
            except OSError as e:
                raise VideoError(path, f"cannot read the video ({e.strerror or e})") from None
            if progress is not None:
                progress(k + 1, len(items))
        return infos

    def _install_clip(self, subject: str, path: Path, info, link: bool) -> None:
        check_name(subject, "subject")
        rel = Path("clips") / subject / path.name
        check_relative_file(rel.as_posix())
        dest = self.root / rel
        self._inside(dest.parent.parent, "clips folder")
        dest.parent.mkdir(parents=True, exist_ok=True)
        self._inside(dest, f"clip file of {subject}/{path.stem}")
        sha = file_sha256(path)
        if link:
            if os.path.lexists(dest):  # left by an add that was killed before the manifest was saved
                os.unlink(dest)
            os.symlink(path.resolve(), dest)
        else:
            atomic_copy(path, dest)
        self.subject(subject).clips[path.stem] = Clip(
            name=path.stem,
            file=rel.as_posix(),
            n_frames=int(info.n_frames),
            fps=float(info.fps),
            width=int(info.width),
            height=int(info.height),
            has_audio=bool(info.has_audio),
            link=bool(link),
            sha256=sha,
        )

    def add_clips(self, subject: str, paths, link: bool = False, progress=None) -> list:
        """Add video files to a subject; returns the new clip names.

        Under the project's lock, from the manifest as it is on disk then (a clip
        another process added meanwhile is kept, and its name is taken).
        """
        with self.writing("add-clip"):
            self.refresh()
            self.subject(subject)
            items = [(subject, Path(p)) for p in paths]
            infos = self._probe_clips(items, progress)
            for (s, p), info in zip(items, infos, strict=True):
                self._install_clip(s, p, info, link)
            self.save()
        return [p.stem for _, p in items]

    def frame_ids(self, subject: str, clips=None) -> list:
        """All ``(clip, index)`` of a subject's clips (all clips, by name, by default)."""
        clips = self.clip_names(subject) if clips is None else clips
        return [(c, i) for c in clips for i in range(self.clip(subject, c).n_frames)]

    def check_frame(self, subject: str, clip: str, index: int) -> None:
        n = self.clip(subject, clip).n_frames
        if not 0 <= int(index) < n:
            raise ProjectError(f"{subject}/{clip}: frame {index} out of range (the clip has {n} frames, 0-{n - 1})")

    # ------------------------------------------------------------------ annotations
    def _path(self, what: str, *parts, names=()) -> Path:
        """``root/parts...``, each name in ``names`` checked, the result checked inside."""
        for kind, n in names:
            check_name(n, kind)
        return self._inside(self.root.joinpath(*parts), what)

    def _annotation_dir(self, subject: str, clip: str) -> Path:
        return self._path(f"annotation folder of {subject}/{clip}", "annotations", subject, clip,
                          names=(("subject", subject), ("clip", clip)))

    def annotation_path(self, subject: str, clip: str, index: int) -> Path:
        """Path of the ``.pts`` file of one annotated frame."""
        index = int(index)
        if not 0 <= index < 10**8:
            raise ProjectError(f"{subject}/{clip}: frame {index} out of range")
        return self._inside(self._annotation_dir(subject, clip) / f"{index:05d}.pts",
                            f"annotation of {subject}/{clip}:{index}")

    def annotated_indices(self, subject: str, clip: str) -> list:
        """Sorted frame indices of a clip that carry a user annotation.

        Raises
        ------
        FileFormatError
            For an annotation file past the clip's last frame (naming it).
        """
        folder = self._annotation_dir(subject, clip)
        if not folder.is_dir():
            return []
        found = sorted(int(p.stem) for p in folder.glob("*.pts") if p.stem.isdigit() and p.stem.isascii())
        n = self.clip(subject, clip).n_frames if clip in self.subject(subject).clips else None
        if n is not None and found and found[-1] >= n:
            bad = folder / f"{found[-1]:05d}.pts"
            raise FileFormatError(bad, f"annotation of frame {found[-1]}, past the last frame of clip "
                                       f"{subject}/{clip} ({n} frames, 0-{n - 1}); remove or rename it")
        return found

    def annotated_frames(self, subject: str) -> list:
        """All annotated ``(clip, index)`` of a subject, clips by name."""
        return [(c, i) for c in self.clip_names(subject) for i in self.annotated_indices(subject, c)]

    def annotation(self, subject: str, clip: str, index: int):
        """The annotation of one frame as (68, 2) points, or None."""
        path = self.annotation_path(subject, clip, index)
        if not path.exists():
            return None
        c = self.clip(subject, clip)
        return validate_points(read_pts(path), path, image_size=(c.width, c.height))

    def annotations(self, subject: str, clip: str) -> dict:
        """All annotations of a clip: ``{index: (68, 2) points}``."""
        return {i: self.annotation(subject, clip, i) for i in self.annotated_indices(subject, clip)}

    def set_annotation(self, subject: str, clip: str, index: int, points) -> Path:
        """Store (atomically) the annotation of one frame."""
        self.check_frame(subject, clip, index)
        c = self.clip(subject, clip)
        path = self.annotation_path(subject, clip, index)
        pts = validate_points(np.asarray(points, dtype=float), path, image_size=(c.width, c.height))
        with self.writing("annotate"):
            write_pts(path, pts)
        return path

    def import_annotations(self, subject: str, clip: str, annotations: dict) -> list:
        """Store many frames' annotations of one clip all at once, or none of them.

        The clip's annotation folder as it will be (what is there, plus these frames)
        is written into a staging folder next to it, ``annotations/<subject>/.<clip>.<tag>.aamstage``,
        which then replaces the folder by renames: the old folder becomes
        ``.<clip>.<tag>.aamold`` and the staging folder takes its name.  A process killed
        before that leaves the old annotations and a staging folder, which the next
        :meth:`open` removes; one killed between the two renames leaves no folder under the
        clip's name, and :meth:`open` renames the old one back.  Either way, nothing of a
        killed import counts as training data.

        Returns
        -------
        list of int
            The frame indices stored.
        """
        c = self.clip(subject, clip)
        checked = {}
        for i, pts in annotations.items():
            self.check_frame(subject, clip, i)
            path = self.annotation_path(subject, clip, i)
            checked[int(i)] = validate_points(np.asarray(pts, dtype=float), path, image_size=(c.width, c.height))
        with self.writing("import-landmarks"):
            final = self._annotation_dir(subject, clip)
            parent = final.parent
            parent.mkdir(parents=True, exist_ok=True)
            self._inside(parent, f"annotation folder of {subject}")
            tag = f"{os.getpid()}-{secrets.token_hex(4)}"
            stage = parent / f".{clip}.{tag}{STAGE_SUFFIX}"
            old = parent / f".{clip}.{tag}{OLD_SUFFIX}"
            try:
                if final.is_dir():  # the other frames' annotations stay
                    shutil.copytree(final, stage, symlinks=True, ignore=_ignore_temps)
                else:
                    stage.mkdir()
                for i, pts in checked.items():
                    write_pts(stage / f"{i:05d}.pts", pts)
                fsync_dir(stage)
                if final.is_dir():
                    os.rename(final, old)
                os.rename(stage, final)  # the import counts from here on
                fsync_dir(parent)
            except BaseException:
                shutil.rmtree(stage, ignore_errors=True)
                if old.is_dir() and not os.path.lexists(final):
                    os.rename(old, final)
                raise
            shutil.rmtree(old, ignore_errors=True)
        return sorted(checked)

    def delete_annotation(self, subject: str, clip: str, index: int) -> bool:
        """Remove one frame's annotation; returns whether there was one."""
        path = self.annotation_path(subject, clip, index)
        with self.writing("annotate"):
            if path.exists():
                path.unlink()
                return True
        return False

    # ------------------------------------------------------------------ reference landmarks
    def reference_path(self, subject: str, clip: str) -> Path:
        """Path of a clip's reference landmarks (evaluation only)."""
        return self._path(f"reference landmarks of {subject}/{clip}", "reference", subject, f"{clip}.npz",
                          names=(("subject", subject), ("clip", clip)))

    def reference_landmarks(self, subject: str, clip: str) -> np.ndarray:
        """(n_frames, 68, 2) reference landmarks; NaN where a frame has none."""
        n = self.clip(subject, clip).n_frames
        path = self.reference_path(subject, clip)
        if not path.exists():
            return np.full((n, 68, 2), np.nan)
        from aamcore.io.npz import REFERENCE_SPEC, read_npz

        return read_npz(path, REFERENCE_SPEC, sizes={"n": n})["points"].astype(np.float64)

    def set_reference_landmarks(self, subject: str, clip: str, indices, points) -> None:
        """Store reference landmarks for some frames of a clip (others kept)."""
        pts = self.reference_landmarks(subject, clip).copy()
        idx = np.asarray(list(indices), dtype=int)
        for i in idx:
            self.check_frame(subject, clip, i)
        with self.writing("import-landmarks"):
            pts = self.reference_landmarks(subject, clip).copy()  # re-read under the lock
            pts[idx] = np.asarray(points, dtype=float)
            atomic_save_npz(self.reference_path(subject, clip), points=pts)

    # ------------------------------------------------------------------ reference frame
    def reference_frame(self, subject: str):
        """The subject's chosen reference frame ``(clip, index)``, or None."""
        return self.subject(subject).reference_frame

    def set_reference_frame(self, subject: str, frame_id) -> None:
        """Choose the subject's reference frame and save the manifest."""
        clip, index = frame_id
        with self.writing("reference"):
            self.refresh()
            self.check_frame(subject, clip, index)
            self.subject(subject).reference_frame = (clip, int(index))
            self.save()

    def set_setting(self, key: str, value) -> None:
        """Change one of the project's settings (:mod:`aamcore.project.settings`) and save
        the manifest; a value the schema refuses raises FileFormatError naming it and
        leaves the project as it was."""
        if key not in SETTINGS_SCHEMA:
            raise AamError(f"unknown setting {key!r}; the settings are {', '.join(SETTINGS_SCHEMA)}")
        checked = validate_settings({key: value}, self.root / MANIFEST)[key]
        with self.writing("settings"):
            self.refresh()
            self.settings[key] = checked
            self.save()  # a failed save puts the project back as the file is

    # ------------------------------------------------------------------ derived data
    def training_clips(self, subject: str) -> list:
        """Clips with at least one annotated frame (they build models and pairs)."""
        return [c for c in self.clip_names(subject) if self.annotated_indices(subject, c)]

    def unseen_clips(self, subject: str) -> list:
        """Clips with no annotated frame: they played no part in training."""
        return [c for c in self.clip_names(subject) if not self.annotated_indices(subject, c)]

    def model_path(self, subject: str) -> Path:
        return self._path(f"model of {subject}", "models", f"{subject}.aam.npz", names=(("subject", subject),))

    def track_path(self, subject: str, clip: str) -> Path:
        return self._path(f"track of {subject}/{clip}", "tracks", subject, f"{clip}.npz",
                          names=(("subject", subject), ("clip", clip)))

    def ssim_path(self) -> Path:
        return self._path("SSIM cache", "correspondence", "ssim.npz")

    def pairs_path(self) -> Path:
        return self._path("pairs", "correspondence", "pairs.json")

    def mapping_path(self, method: str) -> Path:
        return self._path(f"{method} mapping", "mappings", f"{method}.npz", names=(("method", method),))

    @property
    def exports_dir(self) -> Path:
        return self._path("exports folder", "exports")

    def export_path(self, name: str) -> Path:
        """A file directly in ``exports/`` (``name`` a plain file name)."""
        if not isinstance(name, str) or "/" in name or "\\" in name or name in ("", ".", "..") or "\x00" in name:
            raise UnsafePathError(f"{self.root}: export name {_show(name)}: expected a plain file name")
        return self._inside(self.exports_dir / name, "export")

    # ------------------------------------------------------------------ outputs the project reads
    def protected_paths(self) -> list:
        """Resolved paths of every file and folder the project reads as input.

        Clip videos (linked ones' targets too), the annotation and reference folders,
        the models and the manifest: no output (an export, ``transfer --out``,
        ``export-landmarks OUT``) may be written onto or into one of them.
        """
        out = [self.root / MANIFEST, self.root / "annotations", self.root / "reference", self.root / "models",
               self.root / "clips"]
        for s in self.subjects.values():
            for c in s.clips.values():
                out.append(self.root / c.file)
        return [Path(os.path.realpath(p)) for p in out]

    def check_output_path(self, path, what: str = "output") -> Path:
        """``path`` if writing there overwrites nothing the project reads; ProjectError if not."""
        real = Path(os.path.realpath(path))
        for p in self.protected_paths():
            if real == p or p in real.parents:
                raise ProjectError(f"{path}: {what} would overwrite {p}, which the project reads; "
                                   "choose another path")
        return Path(path)

    # ------------------------------------------------------------------ clip checksums
    def clip_checksum(self, subject: str, clip: str) -> str | None:
        """The sha256 recorded for a clip when it was added (None: not recorded yet)."""
        return self.clip(subject, clip).sha256

    def check_clip(self, subject: str, clip: str) -> bool:
        """Whether a clip's video still has the checksum recorded when it was added.

        A clip added before checksums were recorded gets its checksum now (trusted on
        first use; stored in the manifest when the project is writable).

        Raises
        ------
        VideoError
            When the video file is missing or unreadable (naming it).
        """
        from aamcore.errors import VideoError

        path = self.clip_path(subject, clip)
        try:
            actual = file_sha256(path)
        except OSError as e:
            raise VideoError(path, f"clip {subject}/{clip}: cannot read the video ({e.strerror or e})") from None
        c = self.clip(subject, clip)
        if c.sha256 is None:
            c.sha256 = actual
            try:
                self.save()
            except (ProjectError, OSError):
                pass  # read-only project: kept in memory only
            return True
        return c.sha256 == actual

    def outputs_of(self, subject: str, clip: str) -> list:
        """Every derived file that depends on a clip's video (existing ones only).

        Its track; if it is a training clip (annotated), the subject's model, every
        track fitted with that model, the SSIM cache and every mapping; the exports
        made from it (``exports/<clip>_*`` for a source clip, every export for a
        target clip, which may have been the scene of any of them).
        """
        self.clip(subject, clip)
        out = [self.track_path(subject, clip)]
        if self.annotated_indices(subject, clip):
            out.append(self.model_path(subject))
            out += [self.track_path(subject, c) for c in self.clip_names(subject)]
            out.append(self.ssim_path())
            mdir = self._path("mappings folder", "mappings")
            if mdir.is_dir():
                out += sorted(mdir.glob("*.npz"))
        exports = self.exports_dir
        if exports.is_dir():
            if self.subject(subject).role == "target" or self.annotated_indices(subject, clip):
                out += sorted(p for p in exports.iterdir() if p.is_file() and not is_temp_name(p.name))
            else:
                out += sorted(p for p in exports.glob(f"{clip}_*") if p.is_file())
        seen, result = set(), []
        for p in out:
            if p not in seen and os.path.lexists(p):
                seen.add(p)
                result.append(p)
        return result

    def stale_outputs(self, subject: str, clip: str) -> list:
        """The derived files made stale by a change of the clip's video ([] if unchanged)."""
        return [] if self.check_clip(subject, clip) else self.outputs_of(subject, clip)

    def stale_inputs(self, paths) -> dict:
        """Which of ``paths`` a changed clip made stale: ``{(subject, clip): [paths]}``.

        ``paths`` are files a step is about to read (tracks, models, mappings, the SSIM
        cache, exports, or clip videos).  A changed clip's dependents are
        :meth:`outputs_of` and its own video (a step reading the video of a changed clip
        would mix it with annotations, frame counts or a model made from the old one).
        Only clips with a dependent among ``paths`` are hashed (checksums are cached
        per file state, so a second check of the same files costs a ``stat`` each).
        A clip already hashed in this process and unchanged is skipped before its
        dependents are listed: a transfer checks five files, and listing every clip's
        dependents each time cost ~14 ms a check on the demo.
        """
        want = {os.path.realpath(p) for p in paths}
        out: dict = {}
        if not want:
            return out
        for subject in self.subjects.values():
            for clip, c in subject.clips.items():
                video = self.clip_path(subject.name, clip)
                if c.sha256 is not None and cached_sha256(video) == c.sha256:
                    continue
                deps = [video, *self.outputs_of(subject.name, clip)]
                hit = [p for p in deps if os.path.realpath(p) in want]
                if hit and not self.check_clip(subject.name, clip):
                    out[(subject.name, clip)] = hit
        return out

    def require_fresh(self, paths, what: str = "this step") -> None:
        """Refuse to use outputs made from an older version of a clip's video.

        Raises
        ------
        StaleClipError
            Naming the first changed clip, what it made stale, and the way out
            (``aamcore invalidate``, which removes them, then rebuilding).
        """
        stale = self.stale_inputs(paths)
        if not stale:
            return
        (subject, clip), hit = next(iter(stale.items()))
        rel = []
        for p in hit:
            try:
                rel.append(Path(p).relative_to(self.root).as_posix())
            except ValueError:
                rel.append(str(p))
        more = f" (and {len(stale) - 1} more changed clips)" if len(stale) > 1 else ""
        raise StaleClipError(
            f"{self.clip_path(subject, clip)}: the video of clip {subject}/{clip} changed since it was added "
            f"(sha256 no longer {(self.clip(subject, clip).sha256 or '')[:12]}...){more}; {what} would use "
            f"{', '.join(rel[:3])}{' ...' if len(rel) > 3 else ''} made from the old video. Run 'aamcore "
            f"invalidate {self.root} --subject {subject} --clip {clip}' to accept the new video (it removes "
            "what the old one made), then build/track again"
        )

    def invalidate_clip(self, subject: str, clip: str) -> list:
        """Accept a clip's changed video: remove what depended on the old one.

        Under the lock: the clip is probed again (frames, size, rate), its new checksum
        recorded, and :meth:`outputs_of` removed.  Annotations and reference landmarks
        are the user's and are kept.  Returns the paths removed.
        """
        from aamcore.io.video.reader import probe

        with self.writing("invalidate"):
            self.refresh()
            path = self.clip_path(subject, clip)
            removed = []
            for p in self.outputs_of(subject, clip):
                self._inside(p, "stale output")
                try:
                    p.unlink()
                    removed.append(p)
                except FileNotFoundError:
                    pass
            info = probe(path)
            c = self.clip(subject, clip)
            c.n_frames, c.fps = int(info.n_frames), float(info.fps)
            c.width, c.height, c.has_audio = int(info.width), int(info.height), bool(info.has_audio)
            c.sha256 = file_sha256(path)
            ref = self.subject(subject).reference_frame
            if ref is not None and ref[0] == clip and ref[1] >= c.n_frames:
                self.subject(subject).reference_frame = None
            self.save()
        return removed


# ----------------------------------------------------------------------------- staged imports
#: Suffix of the staging folder of :meth:`Project.import_annotations`.
STAGE_SUFFIX = ".aamstage"
#: Suffix of the annotation folder a staged import replaces (removed once the new one stands).
OLD_SUFFIX = ".aamold"


def _ignore_temps(folder, names):
    return [n for n in names if is_temp_name(n)]


# ----------------------------------------------------------------------------- manifest helpers
def _read_manifest(path: Path) -> dict:
    """Read, parse and migrate a manifest (FileFormatError naming it if broken)."""
    try:
        size = path.stat().st_size
        if size > MAX_MANIFEST_BYTES:
            raise FileFormatError(path, f"{size} bytes: too large for a project manifest")
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError, RecursionError) as e:
        raise FileFormatError(path, f"not a readable project manifest ({type(e).__name__}: {e})") from None
    if not isinstance(data, dict):
        raise FileFormatError(path, "not a project manifest (expected a JSON object)")
    return _migrate(data, path)


_MISSING = object()


def _merge3(base, mine, theirs):
    """Three-way merge of JSON values: the changes of ``mine`` and ``theirs`` since ``base``.

    Objects merge key by key (a key added or removed on one side is added or removed);
    for any other value, the side that changed it wins, and ``mine`` where both did.
    """
    if mine == base:
        return theirs
    if theirs == base or theirs == mine:
        return mine
    if isinstance(mine, dict) and isinstance(theirs, dict):
        b = base if isinstance(base, dict) else {}
        out = {}
        for k in list(mine) + [k for k in theirs if k not in mine]:
            v = _merge3(b.get(k, _MISSING), mine.get(k, _MISSING), theirs.get(k, _MISSING))
            if v is not _MISSING:
                out[k] = v
        return out
    return mine
