"""Remembered settings (QSettings): window layout, recent projects, last frame per project.

The location can be redirected with the ``CURATOR_GUI_SETTINGS`` environment
variable (a path to an ``.ini`` file): tests and the screenshot script use it so
that they never touch the user's own settings.
"""

from __future__ import annotations

import functools
import hashlib
import os
from pathlib import Path

from PySide6.QtCore import QSettings

ORGANIZATION = "aam-curator"
APPLICATION = "curator-gui"
ENV = "CURATOR_GUI_SETTINGS"
MAX_RECENT = 8


def make_settings() -> QSettings:
    """The app's QSettings (an ini file at ``$CURATOR_GUI_SETTINGS`` when set)."""
    path = os.environ.get(ENV)
    if path:
        return QSettings(path, QSettings.Format.IniFormat)
    return QSettings(QSettings.Format.IniFormat, QSettings.Scope.UserScope, ORGANIZATION, APPLICATION)


def _list(value) -> list:
    # QSettings returns a str for a one-element list and None for none (ini backend).
    if value is None:
        return []
    if isinstance(value, str):
        return [value]
    return [str(v) for v in value]


def recent_projects(settings: QSettings) -> list:
    """Recent project folders, newest first, that still exist."""
    return [p for p in _list(settings.value("recent/projects")) if (Path(p) / "project.json").is_file()]


def add_recent_project(settings: QSettings, folder) -> list:
    """Put ``folder`` first in the recent list (at most :data:`MAX_RECENT`)."""
    folder = str(Path(folder).resolve())
    items = [folder] + [p for p in _list(settings.value("recent/projects")) if p != folder]
    items = items[:MAX_RECENT]
    settings.setValue("recent/projects", items)
    settings.sync()
    return items


@functools.lru_cache(maxsize=64)
def _project_key(folder) -> str:
    return hashlib.sha1(str(Path(folder).resolve()).encode()).hexdigest()[:12]


def last_frame(settings: QSettings, folder):
    """The ``(subject, clip, index)`` last shown in a project, or None."""
    v = _list(settings.value(f"projects/{_project_key(folder)}/frame"))
    if len(v) != 3 or not v[2].lstrip("-").isdigit():
        return None
    return v[0], v[1], int(v[2])


def set_last_frame(settings: QSettings, folder, key) -> None:
    settings.setValue(f"projects/{_project_key(folder)}/frame", [str(key[0]), str(key[1]), str(int(key[2]))])


def suggested_frames(settings: QSettings, folder) -> dict:
    """The frames Suggest frames last proposed in a project, per subject:
    ``{subject: [(clip, index), ...]}`` (kept across sessions: the list was empty after reopening)."""
    out: dict = {}
    root = f"projects/{_project_key(folder)}/suggested"
    settings.beginGroup(root)
    try:
        for subject in settings.childKeys():
            frames = []
            for item in _list(settings.value(subject)):
                clip, _, index = str(item).rpartition(":")
                if clip and index.isdigit():
                    frames.append((clip, int(index)))
            out[subject] = frames
    finally:
        settings.endGroup()
    return out


def set_suggested_frames(settings: QSettings, folder, subject: str, frames) -> None:
    """Remember a subject's suggested frames (``(clip, index)`` pairs) for the project."""
    settings.setValue(f"projects/{_project_key(folder)}/suggested/{subject}",
                      [f"{clip}:{int(index)}" for clip, index in frames])
