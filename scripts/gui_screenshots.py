"""Save screenshots of every state of the GUI to docs/screenshots/ (offscreen).

Works on a temporary copy of the demo project (the demo is never changed) with
temporary settings.  The copy gets s1's AAM (``aamcore.steps.models.build_subject``) and a
track of the unseen clip bbaf2n (``aamcore.steps.landmarks.track_subject``), so the "tracked"
and "suggestion" states show the library's real results (about 15 s).

Usage: python scripts/gui_screenshots.py [--project projects/demo] [--out docs/screenshots]
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
os.environ.setdefault("QT_QPA_PLATFORM", "offscreen")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--project", type=Path, default=ROOT / "projects" / "demo")
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "screenshots")
    a = ap.parse_args(argv)
    tmp = Path(tempfile.mkdtemp(prefix="gui-shots-"))
    os.environ["CURATOR_GUI_SETTINGS"] = str(tmp / "settings.ini")
    proj_dir = tmp / "demo"
    shutil.copytree(a.project, proj_dir, symlinks=True)
    a.out.mkdir(parents=True, exist_ok=True)

    from PySide6.QtCore import QPoint, Qt
    from PySide6.QtTest import QTest
    from PySide6.QtWidgets import QApplication

    from aamcore.project.project import Project
    from curator_gui import errors
    from curator_gui import main_window as mw
    from curator_gui.app import make_app
    from curator_gui.new_project_dialog import NewProjectDialog

    errors.suppress_dialogs(True)
    app = make_app()
    project = Project.open(proj_dir)
    from aamcore.steps import landmarks, models

    models.build_subject(project, "s1")
    landmarks.track_subject(project, "s1", clips=["bbaf2n"])

    def settle(ms=60):
        for _ in range(5):
            app.processEvents()
        QTest.qWait(ms)

    def shot(widget, name):
        settle()
        path = a.out / f"{name}.png"
        widget.grab().save(str(path))
        print(path)

    w = mw.MainWindow()
    w.resize(1280, 820)
    w.show()
    settle()
    shot(w, "01_welcome_empty")

    w.open_project(proj_dir)
    s = w.session
    s.goto(("s1", "pripzn", 20))
    QApplication.instance().processEvents()
    # Wait for the strip's thumbnails.
    for _ in range(200):
        if len(w.strip.strip_model.thumbs.get(("s1", "pripzn"), {})) == 75:
            break
        QTest.qWait(25)
    shot(w, "02_annotated_frame")

    view = w.steps[0].view
    mouth = [view.viewport_pos_of(i) for i in range(48, 68)]
    xs, ys = [p.x() for p in mouth], [p.y() for p in mouth]
    vp = view.viewport()
    QTest.mousePress(vp, Qt.MouseButton.LeftButton, Qt.KeyboardModifier.NoModifier, QPoint(min(xs) - 8, min(ys) - 8))
    QTest.mouseMove(vp, QPoint(max(xs) + 8, max(ys) + 8))
    shot(w, "03_rubber_band")
    QTest.mouseRelease(vp, Qt.MouseButton.LeftButton, Qt.KeyboardModifier.NoModifier, QPoint(max(xs) + 8, max(ys) + 8))
    shot(w, "04_selection")
    s.clear_selection()

    view.zoom(2.2)
    eye = view.viewport_pos_of(37)
    view.centerOn(view.mapToScene(eye))
    QTest.mouseMove(vp, view.viewport_pos_of(37))
    s.request("numbers")
    shot(w, "05_zoom_hover_numbers")
    s.request("numbers")
    view.fit_to_face()

    s.goto(("s1", "pripzn", 21))
    shot(w, "06_no_landmarks")

    s.goto(("s1", "bbaf2n", 10))
    shot(w, "07_tracked_frame")

    s.goto(("s1", "lrbr4n", 30))
    s.request_suggestion()
    for _ in range(2400):
        if s.doc.kind == "suggestion":
            break
        QTest.qWait(25)
    shot(w, "08_suggestion")

    s.request("help")
    shot(w, "09_shortcuts_overlay")
    s.request("help")

    w.show_step(3)
    shot(w, "10_step_train")
    w.show_step(0)

    d = NewProjectDialog(w)
    d.folder.setText(str(Path.home() / "projects" / "interview"))
    d.source.name.setText("s1")
    d.source.add_files([str(ROOT.parent / "shared/data/grid/s1" / f"{c}.mpg") for c in ("pripzn", "swwv9a", "bbaf2n")])
    d.target.name.setText("s23")
    d.target.add_files([str(ROOT.parent / "shared/data/grid/s23" / f"{c}.mpg") for c in ("priazn", "lrwp9a")])
    d.show()
    shot(d, "11_new_project_dialog")
    d.close()

    w.close()
    w2 = mw.MainWindow()
    w2.resize(1280, 820)
    w2.show()
    shot(w2, "12_welcome_recent")
    w2.close()
    shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
