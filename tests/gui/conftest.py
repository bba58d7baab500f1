"""Fixtures of the GUI tests: temporary settings, two kinds of project, the main window.

- ``project_dir`` / ``project`` / ``window``: a small writable project (s1 pripzn
  annotated on frames 0, 5 and 10, s1 swwv9a tracked with three lost frames, s23
  priazn), for the landmark editor.
- ``demo_dir`` / ``demo_window``: the demo project after the expensive library work
  (both models built, every clip given landmarks, the SSIM matrix cached, automatic
  pairs accepted, the fast mappings trained), for the later workflow steps.

Each template is built once per session; every test gets its own copy (videos are
symlinks, so copies are cheap), so no test sees another test's changes.

Tracks in the demo template: ``pipeline.track_subject`` on every clip takes minutes
on shared cores, so only the clips the preview and export use are really tracked (the
unseen source clip and one target scene: a transfer needs the fitted parameters); the
other clips get their reference landmarks (dlib's points on every frame) as tracks,
which is what the Reference and Correspondence steps need: landmarks on every frame.
"""

from __future__ import annotations

import sys
import threading
import time
import traceback
from pathlib import Path

import numpy as np
import pytest

import repo_data
from aamcore.project.project import Project
from aamcore.project.store import load_model
from aamcore.steps.correspondence import auto_accept, compute_ssim
from aamcore.steps.landmarks import track_subject
from aamcore.steps.mappings import pair_data, train
from aamcore.steps.models import build_subject
from gui_data import save_points_track

#: The small test project: s1 with two clips (pripzn annotated on 0, 5, 10; swwv9a tracked), s23 with one.
ANNOTATED = {("s1", "pripzn"): (0, 5, 10)}
#: Mappings trained in the demo template (gp is left to the test that trains it).
TEMPLATE_METHODS = ("theobald", "ridge", "sparse")
#: Demo clips really tracked (the preview's source clip and target scene).
TRACKED = (("s1", "bbaf2n"), ("s23", "lrwp9a"))
PAIRS = 40


def reference_points(speaker: str, clip: str) -> np.ndarray:
    """The demo's reference landmarks of every frame of a clip, as a writable copy.

    A copy because tests hand these arrays to the GUI, which may change what it is given.
    """
    return repo_data.reference(speaker, clip).copy()


@pytest.fixture(scope="session")
def ref():
    """``ref(speaker, clip)``: the reference points of every frame of a clip (a fresh copy)."""
    return reference_points


@pytest.fixture(autouse=True)
def gui_settings(tmp_path, monkeypatch):
    """Every test gets its own settings file (never the user's) and dialogs are recorded, not shown."""
    path = tmp_path / "settings" / "curator-gui.ini"
    monkeypatch.setenv("CURATOR_GUI_SETTINGS", str(path))
    from curator_gui import errors

    errors.ERRORS_SHOWN.clear()
    errors.QUESTIONS_ASKED.clear()
    errors.ANSWERS.clear()
    errors.suppress_dialogs(True)
    yield path
    errors.suppress_dialogs(False)


@pytest.fixture(autouse=True)
def fail_on_uncaught_exceptions(qapp, tmp_path, monkeypatch):
    """Any exception no code caught fails the test, including those of slots run after it ended.

    PySide6 hands an exception raised in a slot to ``sys.excepthook`` and carries on, so
    a broken slot (e.g. one that runs after the project closed) would otherwise only
    print.  This hook records them; at teardown the pool's last workers are waited for
    and their queued signals delivered, then the test fails if anything was recorded.
    The application's own hook (:mod:`curator_gui.crash`) writes to a log in tmp_path.
    """
    from PySide6.QtCore import QThreadPool

    monkeypatch.setenv("CURATOR_GUI_LOG", str(tmp_path / "crash.log"))
    seen: list = []

    def hook(exc_type, exc, tb):
        seen.append("".join(traceback.format_exception(exc_type, exc, tb)))

    old, old_thread = sys.excepthook, threading.excepthook
    sys.excepthook = hook
    threading.excepthook = lambda a: hook(a.exc_type, a.exc_value, a.exc_traceback)
    yield seen
    QThreadPool.globalInstance().waitForDone(30_000)
    for _ in range(3):
        qapp.processEvents()
    sys.excepthook, threading.excepthook = old, old_thread
    if seen:
        pytest.fail("uncaught exception(s) in the GUI:\n" + "\n".join(seen), pytrace=False)


def _show_window(qtbot, folder: Path, size: tuple[int, int]):
    """A main window on ``folder``, shown offscreen at ``size``."""
    from curator_gui.main_window import MainWindow

    w = MainWindow()
    qtbot.addWidget(w)
    w.resize(*size)
    w.show()
    assert w.open_project(folder)
    qtbot.waitExposed(w)
    return w


# ------------------------------------------------------------------ the small project
@pytest.fixture(scope="session")
def template_project(tmp_path_factory) -> Path:
    """The small project, built once per run (tests use copies: ``project_dir``)."""
    from aamcore.project.project import Project

    root = tmp_path_factory.mktemp("tpl") / "proj"
    clip = repo_data.clip_path
    p = Project.create(
        root,
        ("s1", [clip("s1", "pripzn"), clip("s1", "swwv9a")]),
        ("s23", [clip("s23", "priazn")]),
        link=True,
    )
    for (subject, name), frames in ANNOTATED.items():
        pts = reference_points(subject, name)
        for i in frames:
            p.set_annotation(subject, name, i, pts[i])
    # A track of swwv9a: every frame fitted except 3 lost ones.
    pts = reference_points("s1", "swwv9a")
    lost = np.zeros(len(pts), bool)
    lost[[20, 21, 22]] = True
    tracked = pts.copy()
    tracked[lost] = np.nan
    save_points_track(p, "s1", "swwv9a", tracked, lost)
    return root


@pytest.fixture
def project_dir(template_project, tmp_path) -> Path:
    """This test's own copy of the small project."""
    return repo_data.copy_project(template_project, tmp_path / "proj")


@pytest.fixture
def new_project_dir(tmp_path) -> Path:
    """A project as File > New project leaves it: two subjects' videos, nothing else yet."""
    clip = repo_data.clip_path
    root = tmp_path / "new"
    Project.create(root, ("a", [clip("s1", "pripzn")]), ("b", [clip("s23", "priazn")]), link=True)
    return root


@pytest.fixture
def new_window(qtbot, new_project_dir):
    """The main window on a new project (``new_project_dir``), maximised on a 1024x700 screen
    less a window manager's frame (1000x650)."""
    w = _show_window(qtbot, new_project_dir, (1000, 650))
    yield w
    w.close()


@pytest.fixture
def project(project_dir):
    from aamcore.project.project import Project

    return Project.open(project_dir)


@pytest.fixture
def window(qtbot, project_dir):
    """The main window on this test's copy of the small project, shown offscreen."""
    w = _show_window(qtbot, project_dir, (1200, 800))
    yield w
    w.close()


# ------------------------------------------------------------------ the prepared demo
def _reference_tracks(project) -> None:
    for s in (project.source, project.target):
        for c in project.clip_names(s):
            ref = project.reference_landmarks(s, c)
            lost = ~np.isfinite(ref).all(axis=(1, 2))
            save_points_track(project, s, c, ref, lost)


@pytest.fixture(scope="session")
def prepared_template(tmp_path_factory, demo_project) -> Path:
    """A demo copy after build, tracks, SSIM, automatic pairs and training (made once; tests use ``demo_dir``)."""
    root = repo_data.copy_project(demo_project, tmp_path_factory.mktemp("gui-demo") / "demo")
    p = Project.open(root)
    t0 = time.perf_counter()
    for s in (p.source, p.target):
        build_subject(p, s)
    _reference_tracks(p)
    for subject, clip in TRACKED:
        track_subject(p, subject, [clip])
    stages = {"build+tracks": time.perf_counter() - t0}
    t = time.perf_counter()
    compute_ssim(p)  # cached in correspondence/ssim.npz (the suggested references)
    auto_accept(p, max_pairs=PAIRS)
    src, tgt = load_model(p, p.source), load_model(p, p.target)
    data = pair_data(p, source_aam=src, target_aam=tgt)
    train(p, list(TEMPLATE_METHODS), data=data)
    stages["ssim+pairs+train"] = time.perf_counter() - t
    print(f"\nprepared the GUI test project in {stages}")
    return root


@pytest.fixture
def demo_dir(prepared_template, tmp_path) -> Path:
    """This test's own copy of the prepared demo project."""
    return repo_data.copy_project(prepared_template, tmp_path / "demo")


@pytest.fixture
def demo_window(qtbot, demo_dir):
    """The main window on this test's copy of the prepared demo, shown offscreen."""
    w = _show_window(qtbot, demo_dir, (1400, 900))
    yield w
    w.close()


@pytest.fixture
def open_step(qtbot):
    """``open_step(window, key)``: show a step by a click in the Workflow list; returns the step."""
    return lambda window, key: _open_step(window, qtbot, key)


def _open_step(window, qtbot, key):
    """Show the step ``key`` the way a user does (a click in the Workflow list) and return it."""
    from PySide6.QtCore import Qt

    i = [s.key for s in window.steps].index(key)
    lst = window.step_list
    rect = lst.visualItemRect(lst.item(i))
    qtbot.mouseClick(lst.viewport(), Qt.MouseButton.LeftButton, pos=rect.center())
    assert window.current_step().key == key
    return window.current_step()
