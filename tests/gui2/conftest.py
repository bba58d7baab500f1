"""Fixtures of the workflow-step tests (Reference, Correspondences, Train, Preview, Export).

The expensive library work runs ONCE per session on a copy of the demo
project (``prepared_template``): both models built, every clip given
landmarks, the SSIM matrix cached, automatic pairs accepted and the fast
mappings trained.  Each test works on its own cheap copy of that folder.

Tracks: ``pipeline.track_subject`` on every clip takes minutes on the shared
cores, so only the clips the preview and export use are really tracked (the
unseen source clip and one target scene: a transfer needs the fitted
parameters); the other clips get their reference landmarks (the data's dlib
points on every frame) as tracks, which is what the Reference and
Correspondence steps need: landmarks on every frame.
"""

from __future__ import annotations

import shutil
import time
from pathlib import Path

import numpy as np
import pytest

#: Mappings trained in the session template (gp is left to the test that trains it).
TEMPLATE_METHODS = ("theobald", "ridge", "sparse")
#: Clips really tracked (the preview's source clip and target scene).
TRACKED = (("s1", "bbaf2n"), ("s23", "lrwp9a"))
PAIRS = 40


@pytest.fixture(autouse=True)
def gui_settings(tmp_path, monkeypatch):
    """Every test gets its own settings file (never the user's) and dialogs are recorded, not shown."""
    path = tmp_path / "settings" / "curator-gui.ini"
    monkeypatch.setenv("CURATOR_GUI_SETTINGS", str(path))
    from curator_gui import errors

    errors.ERRORS_SHOWN.clear()
    errors.suppress_dialogs(True)
    yield path
    errors.suppress_dialogs(False)


def _reference_tracks(project) -> None:
    from aamcore.atomic import atomic_save_npz

    for s in (project.source, project.target):
        for c in project.clip_names(s):
            ref = project.reference_landmarks(s, c)
            lost = ~np.isfinite(ref).all(axis=(1, 2))
            atomic_save_npz(project.track_path(s, c), points=ref, lost=lost, annotated=np.zeros(len(ref), bool))


@pytest.fixture(scope="session")
def prepared_template(tmp_path_factory, demo_project):
    """The demo project after build, tracks, SSIM, automatic pairs and training (made once)."""
    from aamcore import pipeline
    from aamcore.project import Project

    root = tmp_path_factory.mktemp("gui2") / "demo"
    shutil.copytree(demo_project, root, symlinks=True)
    p = Project.open(root)
    t0 = time.perf_counter()
    for s in (p.source, p.target):
        pipeline.build_subject(p, s)
    _reference_tracks(p)
    for subject, clip in TRACKED:
        pipeline.track_subject(p, subject, [clip])
    stages = {"build+tracks": time.perf_counter() - t0}
    needed = ("compute_ssim", "auto_accept", "train", "pair_data", "load_model")
    if all(hasattr(pipeline, n) for n in needed):
        t = time.perf_counter()
        pipeline.compute_ssim(p)  # cached in correspondence/ssim.npz (the suggested references)
        pipeline.auto_accept(p, max_pairs=PAIRS)
        src, tgt = pipeline.load_model(p, p.source), pipeline.load_model(p, p.target)
        data = pipeline.pair_data(p, source_aam=src, target_aam=tgt)
        pipeline.train(p, list(TEMPLATE_METHODS), data=data)
        stages["ssim+pairs+train"] = time.perf_counter() - t
    print(f"\nprepared the GUI test project in {stages}")
    return root


@pytest.fixture
def project_dir(prepared_template, tmp_path) -> Path:
    dest = tmp_path / "demo"
    shutil.copytree(prepared_template, dest, symlinks=True)
    return dest


@pytest.fixture
def window(qtbot, project_dir):
    """The main window on a copy of the prepared project, shown offscreen."""
    from curator_gui.main_window import MainWindow

    w = MainWindow()
    qtbot.addWidget(w)
    w.resize(1400, 900)
    w.show()
    assert w.open_project(project_dir)
    qtbot.waitExposed(w)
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
