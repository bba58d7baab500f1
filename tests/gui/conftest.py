"""Fixtures of the GUI tests: a small writable project, temporary settings, the window."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

DATA = Path(__file__).resolve().parents[3] / "shared" / "data"
if not DATA.is_dir():
    DATA = Path("/work/shared/data")

#: The small test project: s1 with two clips (pripzn annotated on 0, 5, 10; swwv9a tracked), s23 with one.
ANNOTATED = {("s1", "pripzn"): (0, 5, 10)}


def reference_points(speaker: str, clip: str) -> np.ndarray:
    """dlib's 68 points for every frame of a clip (the data's reference landmarks)."""
    with open(DATA / "landmarks" / f"{speaker}_{clip}.landmarks.json") as f:
        return np.asarray(json.load(f)["points"], dtype=float)


@pytest.fixture(scope="session")
def ref():
    """``ref(speaker, clip)``: the reference points of every frame of a clip."""
    return reference_points


@pytest.fixture(autouse=True)
def gui_settings(tmp_path, monkeypatch):
    """Every test gets its own settings file: never the user's."""
    path = tmp_path / "settings" / "curator-gui.ini"
    monkeypatch.setenv("CURATOR_GUI_SETTINGS", str(path))
    from curator_gui import errors

    errors.ERRORS_SHOWN.clear()
    errors.suppress_dialogs(True)
    yield path
    errors.suppress_dialogs(False)


@pytest.fixture(scope="session")
def template_project(tmp_path_factory, shared_data):
    """Built once per run; tests get copies (videos are symlinks, so copies are cheap)."""
    from aamcore.atomic import atomic_save_npz
    from aamcore.project import Project

    root = tmp_path_factory.mktemp("tpl") / "proj"
    grid = shared_data / "grid"
    p = Project.create(
        root,
        ("s1", [grid / "s1" / "pripzn.mpg", grid / "s1" / "swwv9a.mpg"]),
        ("s23", [grid / "s23" / "priazn.mpg"]),
        link=True,
    )
    for (subject, clip), frames in ANNOTATED.items():
        pts = reference_points(subject, clip)
        for i in frames:
            p.set_annotation(subject, clip, i, pts[i])
    # A track of swwv9a: every frame fitted except 3 lost ones.
    pts = reference_points("s1", "swwv9a")
    lost = np.zeros(len(pts), bool)
    lost[[20, 21, 22]] = True
    tracked = pts.copy()
    tracked[lost] = np.nan
    atomic_save_npz(p.track_path("s1", "swwv9a"), points=tracked, lost=lost, annotated=np.zeros(len(pts), bool))
    return root


@pytest.fixture
def project_dir(template_project, tmp_path):
    dest = tmp_path / "proj"
    shutil.copytree(template_project, dest, symlinks=True)
    return dest


@pytest.fixture
def project(project_dir):
    from aamcore.project import Project

    return Project.open(project_dir)


@pytest.fixture
def window(qtbot, project_dir):
    """The main window on a copy of the test project, shown offscreen."""
    from curator_gui.main_window import MainWindow

    w = MainWindow()
    qtbot.addWidget(w)
    w.resize(1200, 800)
    w.show()
    assert w.open_project(project_dir)
    qtbot.waitExposed(w)
    yield w
    w.close()
