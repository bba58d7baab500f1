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
"""

from __future__ import annotations

import json
import os
import re
import shutil
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from aamcore.errors import AamError, FileFormatError, ProjectError
from aamcore.io.atomic import atomic_save_npz, atomic_write_json

#: Version of the manifest layout this code writes.
SCHEMA_VERSION = 1
MANIFEST = "project.json"
ROLES = ("source", "target")
_NAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]*$")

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

    def to_json(self) -> dict:
        return {
            "file": self.file,
            "n_frames": self.n_frames,
            "fps": self.fps,
            "width": self.width,
            "height": self.height,
            "has_audio": self.has_audio,
        }

    @classmethod
    def from_json(cls, name: str, d: dict) -> Clip:
        return cls(
            name=name,
            file=str(d["file"]),
            n_frames=int(d["n_frames"]),
            fps=float(d["fps"]),
            width=int(d["width"]),
            height=int(d["height"]),
            has_audio=bool(d["has_audio"]),
        )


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
    def from_json(cls, name: str, d: dict) -> Subject:
        ref = d.get("reference_frame")
        return cls(
            name=name,
            role=str(d["role"]),
            clips={n: Clip.from_json(n, c) for n, c in d.get("clips", {}).items()},
            reference_frame=(str(ref["clip"]), int(ref["index"])) if ref else None,
        )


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
        for s in data.get("subjects", []):
            subjects[s["name"]] = {
                "role": s["role"],
                "clips": {c["name"]: {k: v for k, v in c.items() if k != "name"} for c in s.get("clips", [])},
                "reference_frame": s.get("reference_frame"),
            }
        data = {
            "schema_version": 1,
            "name": data.get("name", path.parent.name),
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
        self.name = name
        self.subjects = subjects
        self.settings = {**DEFAULT_SETTINGS, **settings}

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
        for (subject, path), info in zip([(s, Path(c)) for s, _, c in plan], probed, strict=True):
            proj._install_clip(subject, path, info, link)
        proj.save()
        return proj

    @classmethod
    def open(cls, root) -> Project:
        """Open an existing project folder (migrating an older manifest in memory)."""
        root = Path(root)
        path = root / MANIFEST
        if not path.is_file():
            raise ProjectError(f"{root}: not a project folder (no {MANIFEST})")
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
            raise FileFormatError(path, f"not a readable project manifest ({e})") from None
        if not isinstance(data, dict):
            raise FileFormatError(path, "not a project manifest (expected a JSON object)")
        data = _migrate(data, path)
        try:
            subjects = {n: Subject.from_json(n, s) for n, s in data["subjects"].items()}
        except (KeyError, TypeError, ValueError, AttributeError) as e:
            raise FileFormatError(path, f"broken subject entry ({e!r})") from None
        for s in subjects.values():
            if s.role not in ROLES:
                raise FileFormatError(path, f"subject {s.name!r} has role {s.role!r}, expected source or target")
        return cls(root, data.get("name", root.name), subjects, data.get("settings", {}) or {})

    def to_json(self) -> dict:
        """The manifest as a JSON-able dict."""
        return {
            "schema_version": SCHEMA_VERSION,
            "name": self.name,
            "subjects": {n: s.to_json() for n, s in self.subjects.items()},
            "settings": self.settings,
        }

    def save(self) -> None:
        """Write the manifest atomically."""
        atomic_write_json(self.root / MANIFEST, self.to_json())

    # ------------------------------------------------------------------ subjects, clips
    def _check_name(self, name: str, what: str) -> None:
        if not _NAME_RE.match(name or ""):
            raise ProjectError(f"{what} name {name!r}: use letters, digits, '_', '-' or '.'")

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
        """Absolute path of a clip's video file."""
        return self.root / self.clip(subject, clip).file

    def _probe_clips(self, items, progress=None) -> list:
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
            infos.append(probe(path))
            if progress is not None:
                progress(k + 1, len(items))
        return infos

    def _install_clip(self, subject: str, path: Path, info, link: bool) -> None:
        rel = Path("clips") / subject / path.name
        dest = self.root / rel
        dest.parent.mkdir(parents=True, exist_ok=True)
        if link:
            os.symlink(path.resolve(), dest)
        else:
            tmp = dest.with_name(f".{dest.name}.tmp")
            shutil.copyfile(path, tmp)
            os.replace(tmp, dest)
        self.subject(subject).clips[path.stem] = Clip(
            name=path.stem,
            file=rel.as_posix(),
            n_frames=int(info.n_frames),
            fps=float(info.fps),
            width=int(info.width),
            height=int(info.height),
            has_audio=bool(info.has_audio),
        )

    def add_clips(self, subject: str, paths, link: bool = False, progress=None) -> list:
        """Add video files to a subject; returns the new clip names."""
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
    def _annotation_dir(self, subject: str, clip: str) -> Path:
        return self.root / "annotations" / subject / clip

    def annotation_path(self, subject: str, clip: str, index: int) -> Path:
        """Path of the ``.pts`` file of one annotated frame."""
        return self._annotation_dir(subject, clip) / f"{int(index):05d}.pts"

    def annotated_indices(self, subject: str, clip: str) -> list:
        """Sorted frame indices of a clip that carry a user annotation."""
        folder = self._annotation_dir(subject, clip)
        if not folder.is_dir():
            return []
        return sorted(int(p.stem) for p in folder.glob("*.pts") if p.stem.isdigit())

    def annotated_frames(self, subject: str) -> list:
        """All annotated ``(clip, index)`` of a subject, clips by name."""
        return [(c, i) for c in self.clip_names(subject) for i in self.annotated_indices(subject, c)]

    def annotation(self, subject: str, clip: str, index: int):
        """The annotation of one frame as (68, 2) points, or None."""
        from aamcore.io.landmarks.formats import read_pts

        path = self.annotation_path(subject, clip, index)
        if not path.exists():
            return None
        return read_pts(path)

    def annotations(self, subject: str, clip: str) -> dict:
        """All annotations of a clip: ``{index: (68, 2) points}``."""
        return {i: self.annotation(subject, clip, i) for i in self.annotated_indices(subject, clip)}

    def set_annotation(self, subject: str, clip: str, index: int, points) -> Path:
        """Store (atomically) the annotation of one frame."""
        from aamcore.io.landmarks.formats import validate_points, write_pts

        self.check_frame(subject, clip, index)
        c = self.clip(subject, clip)
        path = self.annotation_path(subject, clip, index)
        pts = validate_points(np.asarray(points, dtype=float), path, image_size=(c.width, c.height))
        write_pts(path, pts)
        return path

    def delete_annotation(self, subject: str, clip: str, index: int) -> bool:
        """Remove one frame's annotation; returns whether there was one."""
        path = self.annotation_path(subject, clip, index)
        if path.exists():
            path.unlink()
            return True
        return False

    # ------------------------------------------------------------------ reference landmarks
    def reference_path(self, subject: str, clip: str) -> Path:
        """Path of a clip's reference landmarks (evaluation only)."""
        return self.root / "reference" / subject / f"{clip}.npz"

    def reference_landmarks(self, subject: str, clip: str) -> np.ndarray:
        """(n_frames, 68, 2) reference landmarks; NaN where a frame has none."""
        n = self.clip(subject, clip).n_frames
        path = self.reference_path(subject, clip)
        if not path.exists():
            return np.full((n, 68, 2), np.nan)
        with np.load(path) as z:
            pts = z["points"]
        if pts.shape != (n, 68, 2):
            raise FileFormatError(path, f"reference landmarks have shape {pts.shape}, expected {(n, 68, 2)}")
        return pts

    def set_reference_landmarks(self, subject: str, clip: str, indices, points) -> None:
        """Store reference landmarks for some frames of a clip (others kept)."""
        pts = self.reference_landmarks(subject, clip).copy()
        idx = np.asarray(list(indices), dtype=int)
        for i in idx:
            self.check_frame(subject, clip, i)
        pts[idx] = np.asarray(points, dtype=float)
        atomic_save_npz(self.reference_path(subject, clip), points=pts)

    # ------------------------------------------------------------------ reference frame
    def reference_frame(self, subject: str):
        """The subject's chosen reference frame ``(clip, index)``, or None."""
        return self.subject(subject).reference_frame

    def set_reference_frame(self, subject: str, frame_id) -> None:
        """Choose the subject's reference frame and save the manifest."""
        clip, index = frame_id
        self.check_frame(subject, clip, index)
        self.subject(subject).reference_frame = (clip, int(index))
        self.save()

    # ------------------------------------------------------------------ derived data
    def training_clips(self, subject: str) -> list:
        """Clips with at least one annotated frame (they build models and pairs)."""
        return [c for c in self.clip_names(subject) if self.annotated_indices(subject, c)]

    def unseen_clips(self, subject: str) -> list:
        """Clips with no annotated frame: they played no part in training."""
        return [c for c in self.clip_names(subject) if not self.annotated_indices(subject, c)]

    def model_path(self, subject: str) -> Path:
        return self.root / "models" / f"{subject}.aam.npz"

    def track_path(self, subject: str, clip: str) -> Path:
        return self.root / "tracks" / subject / f"{clip}.npz"

    def ssim_path(self) -> Path:
        return self.root / "correspondence" / "ssim.npz"

    def pairs_path(self) -> Path:
        return self.root / "correspondence" / "pairs.json"

    def mapping_path(self, method: str) -> Path:
        return self.root / "mappings" / f"{method}.npz"

    @property
    def exports_dir(self) -> Path:
        return self.root / "exports"
