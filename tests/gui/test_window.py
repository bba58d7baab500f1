"""The window driven as a user would: mouse on the viewport, keys, offscreen."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest
from PySide6.QtCore import QPoint, Qt

import repo_data
from aamcore.io.landmarks.pts import read_pts
from curator_gui.model import FrameKey


def disk(window, key):
    path = window.project.annotation_path(*key)
    return read_pts(path) if path.exists() else None


def view_of(window):
    return window.steps[0].view


def drag(qtbot, view, start: QPoint, end: QPoint, steps: int = 4, modifier=Qt.KeyboardModifier.NoModifier):
    vp = view.viewport()
    qtbot.mousePress(vp, Qt.MouseButton.LeftButton, modifier, start)
    for k in range(1, steps + 1):
        qtbot.mouseMove(vp, start + (end - start) * (k / steps))
    qtbot.mouseRelease(vp, Qt.MouseButton.LeftButton, modifier, end)


def scale(view):
    return view.transform().m11()


def test_opens_on_the_first_annotated_frame(window, ref):
    s = window.session
    assert s.key == FrameKey("s1", "pripzn", 0)
    assert window.steps[0].pill.text() == "ANNOTATED"
    assert window.tree.topLevelItemCount() == 2
    clip_item = window.tree.topLevelItem(0).child(0)
    assert clip_item.text(0) == "pripzn" and clip_item.text(1) == "3 / 75"
    assert window.strip.strip_model.rowCount() == 75


def test_drag_a_point_then_undo_redo_on_disk(window, qtbot):
    view, s = view_of(window), window.session
    key = s.key
    before = disk(window, key)
    i = 30  # nose tip
    start = view.viewport_pos_of(i)
    assert view.point_at(start) == i
    drag(qtbot, view, start, start + QPoint(20, 10))
    after = disk(window, key)
    moved = np.flatnonzero(np.abs(after - before).sum(axis=1) > 1e-6)
    assert list(moved) == [i]
    expected = np.array([20, 10]) / scale(view)
    np.testing.assert_allclose(after[i] - before[i], expected, atol=0.05)
    assert window.undo_stack.count() == 1  # the whole drag is one command
    qtbot.keyClick(view, Qt.Key.Key_Z, Qt.KeyboardModifier.ControlModifier)
    np.testing.assert_allclose(disk(window, key), before, atol=1e-3)
    qtbot.keyClick(view, Qt.Key.Key_Z, Qt.KeyboardModifier.ControlModifier | Qt.KeyboardModifier.ShiftModifier)
    np.testing.assert_allclose(disk(window, key), after, atol=1e-3)


def test_rubber_band_select_and_move_several(window, qtbot):
    view, s = view_of(window), window.session
    key = s.key
    before = disk(window, key)
    mouth = list(range(48, 68))
    pos = np.array([[view.viewport_pos_of(i).x(), view.viewport_pos_of(i).y()] for i in mouth])
    lo, hi = pos.min(axis=0) - 6, pos.max(axis=0) + 6
    drag(qtbot, view, QPoint(*lo), QPoint(*hi))
    assert s.doc.selection >= set(mouth)
    sel = sorted(s.doc.selection)
    # Drag one selected point: the whole selection moves, as one command.
    start = view.viewport_pos_of(57)
    drag(qtbot, view, start, start + QPoint(0, 15))
    after = disk(window, key)
    d = after - before
    np.testing.assert_allclose(d[sel], np.tile([0, 15 / scale(view)], (len(sel), 1)), atol=0.05)
    others = [i for i in range(68) if i not in sel]
    np.testing.assert_allclose(d[others], 0, atol=1e-6)
    assert window.undo_stack.count() == 1
    qtbot.keyClick(view, Qt.Key.Key_Z, Qt.KeyboardModifier.ControlModifier)
    np.testing.assert_allclose(disk(window, key), before, atol=1e-3)


def test_keys_navigate(window, qtbot):
    view, s = view_of(window), window.session
    qtbot.keyClick(view, Qt.Key.Key_Right)
    assert s.key.index == 1 and window.steps[0].pill.text() == "NO LANDMARKS"
    qtbot.keyClick(view, Qt.Key.Key_D)
    assert s.key.index == 2
    qtbot.keyClick(view, Qt.Key.Key_Left)
    assert s.key.index == 1
    qtbot.keyClick(view, Qt.Key.Key_End)
    assert s.key.index == 74
    qtbot.keyClick(view, Qt.Key.Key_Home)
    qtbot.keyClick(view, Qt.Key.Key_N)  # next unannotated: 0 is annotated
    assert s.key.index == 1
    qtbot.keyClick(view, Qt.Key.Key_PageDown)
    assert s.key == FrameKey("s1", "swwv9a", 0)
    assert window.steps[0].pill.text() == "TRACKED"
    assert window.strip.currentIndex().row() == 0
    assert window.strip.strip_model.clip == "swwv9a"


def test_copy_previous_and_accept_with_keys(window, qtbot, ref):
    view, s = view_of(window), window.session
    s.goto(("s1", "pripzn", 3))
    qtbot.keyClick(view, Qt.Key.Key_C)
    np.testing.assert_allclose(disk(window, s.key), ref("s1", "pripzn")[0], atol=1e-3)
    assert window.strip.strip_model.states[3] == "annotated"
    assert window.tree.topLevelItem(0).child(0).text(1) == "4 / 75"
    s.goto(("s1", "swwv9a", 8))
    qtbot.keyClick(view, Qt.Key.Key_Return)
    np.testing.assert_allclose(disk(window, s.key), ref("s1", "swwv9a")[8], atol=1e-3)
    assert window.steps[0].pill.text() == "ANNOTATED"


def test_tracked_points_are_drawn_hollow_and_promoted_on_edit(window, qtbot):
    view, s = view_of(window), window.session
    s.goto(("s1", "swwv9a", 5))
    assert all(p.kind == "tracked" for p in view._points)
    assert view._lines["upper"].pen().style() == Qt.PenStyle.DashLine
    start = view.viewport_pos_of(8)
    drag(qtbot, view, start, start + QPoint(-10, 0))
    assert disk(window, s.key) is not None and all(p.kind == "annotation" for p in view._points)


def test_hover_names_the_point(window, qtbot):
    view = view_of(window)
    qtbot.mouseMove(view.viewport(), view.viewport_pos_of(36))
    # iBUG's numbers (1-68, as its figure and .pts files count), with the name they match
    qtbot.waitUntil(lambda: window.hover_label.text().startswith("Point 37 right_eye 1 (upper)"), timeout=2000)
    assert view._points[36].toolTip() == "37 right_eye 1 (upper)"
    # Moved under the cursor (an edit; a drag in the review): the position shown follows.
    x, y = window.session.doc.points[36]
    window.session.move_points([36], [[x + 2.5, y]])
    nx, ny = window.session.doc.points[36]
    assert nx == x + 2.5 and window.hover_label.text().endswith(f"at ({nx:.1f}, {ny:.1f})")


def test_wheel_zoom_and_fit(window, qtbot):
    view = view_of(window)
    s0 = scale(view)
    view.zoom(2.0)
    assert scale(view) == pytest.approx(2 * s0)
    qtbot.keyClick(view, Qt.Key.Key_F)
    assert scale(view) == pytest.approx(s0, rel=1e-6)
    qtbot.keyClick(view, Qt.Key.Key_Minus)
    assert scale(view) < s0
    qtbot.keyClick(view, Qt.Key.Key_I)
    assert view._numbers[36].isVisible() and view._numbers[36].text() == "37"


def test_help_overlay_lists_every_shortcut(window, qtbot):
    from curator_gui import keymap

    view, help_ = view_of(window), window.steps[0].help
    qtbot.keyClick(view, "?")
    assert help_.isVisible()
    qtbot.keyClick(view, "?")
    assert not help_.isVisible()
    qtbot.keyClick(view, Qt.Key.Key_Question, Qt.KeyboardModifier.ShiftModifier)
    assert help_.isVisible()
    texts = " ".join(w.text() for w in help_.findChildren(type(window.hover_label)))
    for b in keymap.BINDINGS:
        assert b.help.replace("/", "&#x2F;")[:12] in texts or b.help[:12] in texts
    qtbot.keyClick(view, Qt.Key.Key_Escape)
    assert not help_.isVisible()


def test_help_overlay_is_readable_on_a_small_screen(window, qtbot):
    # At 1024x700 the editor is about 520 px wide: the list had been squeezed into it,
    # rows drawn over each other and texts cut mid-word. Now it is one column that
    # scrolls; no label overlaps another and none is cut.
    from PySide6.QtCore import QRect
    from PySide6.QtWidgets import QLabel

    window.resize(1024, 700)
    qtbot.wait(50)
    view, help_ = view_of(window), window.steps[0].help
    qtbot.keyClick(view, "?")
    qtbot.wait(50)
    assert help_.isVisible() and help_.width() < help_.TWO_COLUMNS_FROM
    assert help_.columns == 1 and help_.scroll.verticalScrollBar().maximum() > 0
    labels = [w for w in help_.list.findChildren(QLabel) if w.text()]
    boxes = [QRect(w.mapTo(help_.list, w.rect().topLeft()), w.size()) for w in labels]
    for i, a in enumerate(boxes):
        for b in boxes[i + 1:]:
            assert not a.intersects(b), (labels[boxes.index(a)].text(), a, b)
    for w in labels:
        assert w.height() >= (w.heightForWidth(w.width()) if w.wordWrap() else w.sizeHint().height())
        assert w.mapTo(help_.list, w.rect().topRight()).x() <= help_.list.width()
    qtbot.keyClick(view, Qt.Key.Key_Escape)
    # A large editor has room for two columns.
    window.resize(1600, 1000)
    qtbot.wait(50)
    qtbot.keyClick(view, "?")
    qtbot.wait(50)
    assert help_.width() >= help_.TWO_COLUMNS_FROM and help_.columns == 2
    qtbot.keyClick(view, Qt.Key.Key_Escape)


def test_suggestion_via_library_call(window, qtbot, monkeypatch, ref):
    from types import SimpleNamespace

    import curator_gui.main_window as mw

    calls = []

    def fake_suggest(project, subject, clip, index, image=None):
        calls.append((subject, clip, index))
        return SimpleNamespace(points=ref(subject, clip)[index], confidence=0.73, kind="aam")

    monkeypatch.setattr(mw, "suggest_landmarks", fake_suggest)
    view, s = view_of(window), window.session
    assert window.actions["suggest"].isEnabled()
    s.goto(("s1", "pripzn", 30))
    qtbot.keyClick(view, Qt.Key.Key_S)
    qtbot.waitUntil(lambda: s.doc.kind == "suggestion", timeout=5000)
    assert calls == [("s1", "pripzn", 30)]
    assert "0.73" in window.steps[0].state_label.text()
    assert disk(window, s.key) is None
    qtbot.keyClick(view, Qt.Key.Key_Return)
    np.testing.assert_allclose(disk(window, s.key), ref("s1", "pripzn")[30], atol=1e-3)


def test_library_errors_become_a_dialog_message(window, qtbot, monkeypatch):
    import curator_gui.main_window as mw
    from aamcore.errors import ModelError
    from curator_gui import errors

    def failing(project, subject, clip, index, image=None):
        raise ModelError("models/s1.aam.npz: no model yet; build it first (aamcore build)")

    monkeypatch.setattr(mw, "suggest_landmarks", failing)
    qtbot.keyClick(view_of(window), Qt.Key.Key_S)
    qtbot.waitUntil(lambda: bool(errors.ERRORS_SHOWN), timeout=5000)
    assert errors.ERRORS_SHOWN == ["models/s1.aam.npz: no model yet; build it first (aamcore build)"]
    assert "Traceback" not in errors.ERRORS_SHOWN[0]


def test_open_a_bad_folder_shows_the_error(window, tmp_path):
    from curator_gui import errors

    assert not window.open_project(tmp_path / "nowhere")
    assert "not a project folder" in errors.ERRORS_SHOWN[-1]


def test_thumbnails_decode_off_thread_and_fill_the_cache(window, qtbot):
    m = window.strip.strip_model
    qtbot.waitUntil(lambda: len(m.thumbs.get(("s1", "pripzn"), {})) == 75, timeout=20000)
    assert ("s1", "pripzn", 40) in window.frames


def test_reopening_shows_saved_work_and_remembers_the_frame(qtbot, project_dir, gui_settings):
    from curator_gui.main_window import MainWindow

    w = MainWindow()
    qtbot.addWidget(w)
    w.show()
    w.open_project(project_dir)
    w.session.goto(("s1", "pripzn", 12))
    w.session.copy_previous()
    w.steps_stack.setCurrentIndex(0)
    step = w.steps[0]
    qtbot.mouseClick(step.suggest_button, Qt.MouseButton.LeftButton)
    qtbot.waitUntil(lambda: step.suggested_list.count() == 8, timeout=120000)
    suggested = [step.suggested_list.item(i).text() for i in range(8)]
    w.close()
    w2 = MainWindow()
    qtbot.addWidget(w2)
    assert str(project_dir.resolve()) in w2.welcome.recent.item(0).text()
    w2.open_project(project_dir)
    assert w2.session.key == FrameKey("s1", "pripzn", 12)
    assert w2.session.doc.kind == "annotation"
    assert gui_settings.is_file()
    # The suggested frames are there again (the list was empty after reopening).
    lst = w2.steps[0].suggested_list
    assert [lst.item(i).text() for i in range(lst.count())] == suggested
    w2.close()


def test_steps_are_a_stack(window, qtbot):
    from curator_gui.steps import STEP_CLASSES, StepWidget

    assert STEP_CLASSES[0].key == "landmarks" and len(STEP_CLASSES) == 5
    assert all(issubclass(c, StepWidget) for c in STEP_CLASSES)
    assert [window.step_list.item(i).text().split()[0] for i in range(5)] == ["1", "2", "3", "4", "5"]
    other = next(i for i, c in enumerate(STEP_CLASSES) if not c.uses_editor_keys)
    window.step_list.setCurrentRow(other)
    assert window.current_step() is window.steps[other]
    assert not window.actions["next_frame"].isEnabled()  # no hidden edits from another step
    window.show_step(0)
    assert window.current_step().key == "landmarks" and window.strip_dock.isVisible()
    assert window.actions["next_frame"].isEnabled()


def test_create_project_from_videos(qtbot, tmp_path):
    from curator_gui.main_window import MainWindow

    w = MainWindow()
    qtbot.addWidget(w)
    worker = w.create_project(tmp_path / "new", ("s1", [repo_data.clip_path("s1", "bbaf2n")]),
                              ("s23", [repo_data.clip_path("s23", "lrwp9a")]), link=True)
    qtbot.waitUntil(lambda: w.project is not None, timeout=20000)
    assert w.project.root == tmp_path / "new"
    assert w.session.key == FrameKey("s1", "bbaf2n", 0) and w.session.doc.kind == "none"
    assert worker is not None
    w.close()


def test_new_project_dialog_checks_the_form(qtbot, tmp_path):
    from curator_gui.new_project_dialog import NewProjectDialog

    d = NewProjectDialog()
    qtbot.addWidget(d)
    assert d.problem() == "Choose a project folder."
    d.folder.setText(str(tmp_path / "p"))
    d.source.add_files([str(tmp_path / "a.mpg")])  # the form checks names, not the files
    assert "target" in d.problem()
    d.target.add_files([str(tmp_path / "b.mpg")])
    d.target.name.setText("source")
    assert "different names" in d.problem()
    d.target.name.setText("t")
    assert d.problem() == ""
    v = d.values()
    assert v["source"] == ("source", [tmp_path / "a.mpg"]) and v["target"][0] == "t"


def test_new_project_dialog_message_follows_the_corrections(qtbot, tmp_path):
    # The review: "Choose a project folder." stayed under the form after the folder was chosen.
    from PySide6.QtCore import Qt
    from PySide6.QtWidgets import QDialogButtonBox

    from curator_gui.new_project_dialog import NewProjectDialog

    d = NewProjectDialog()
    qtbot.addWidget(d)
    d.show()
    assert d.error.text() == ""
    create = d.findChild(QDialogButtonBox).button(QDialogButtonBox.StandardButton.Ok)
    qtbot.mouseClick(create, Qt.MouseButton.LeftButton)
    assert d.error.text() == "Choose a project folder." and d.isVisible()
    qtbot.keyClicks(d.folder, str(tmp_path / "p"))
    assert "video" in d.error.text() and "source" in d.error.text()
    d.source.add_files([str(tmp_path / "a.mpg")])
    assert "target" in d.error.text()
    d.target.add_files([str(tmp_path / "b.mpg")])
    assert d.error.text() == ""


def test_the_video_dialogs_list_phone_and_flash_files(qtbot, tmp_path):
    # The filter had no .flv and no .m4v: a studio's Flash clips were hidden in the dialog.
    from PySide6.QtWidgets import QFileDialog, QListView

    from curator_gui.new_project_dialog import VIDEO_FILTER

    for name in ("IMG_0001.MOV", "take1.flv", "clip.m4v", "cam.MTS", "notes.txt", "face.png"):
        (tmp_path / name).write_bytes(b"")
    d = QFileDialog(None, "Videos", str(tmp_path), VIDEO_FILTER)
    d.setOption(QFileDialog.Option.DontUseNativeDialog)
    qtbot.addWidget(d)
    d.show()
    view = d.findChild(QListView, "listView")

    def listed():
        root = view.rootIndex()
        return sorted(view.model().index(i, 0, root).data() for i in range(view.model().rowCount(root)))

    qtbot.waitUntil(lambda: len(listed()) > 0, timeout=5000)
    assert listed() == ["IMG_0001.MOV", "cam.MTS", "clip.m4v", "take1.flv"]


def test_main_opens_the_project_argument(project_dir, tmp_path):
    # In a child process: app.exec() and quit() would leave this process's event loop unusable.
    import os
    import subprocess
    import sys

    code = (
        "import sys\n"
        "from PySide6.QtCore import QTimer\n"
        "from PySide6.QtWidgets import QApplication\n"
        "from curator_gui import app\n"
        "app.make_app()  # timers need the application first\n"
        "def check():\n"
        "    w = [x for x in QApplication.topLevelWidgets() if type(x).__name__ == 'MainWindow'][0]\n"
        "    print('KEY', tuple(w.session.key), flush=True)\n"
        "    QApplication.instance().quit()\n"
        "QTimer.singleShot(500, check)\n"
        "sys.exit(app.main([sys.argv[1]]))\n"
    )
    env = dict(os.environ, QT_QPA_PLATFORM="offscreen", CURATOR_GUI_SETTINGS=str(tmp_path / "s.ini"))
    out = subprocess.run([sys.executable, "-c", code, str(project_dir)], capture_output=True, text=True,
                         env=env, timeout=60)
    assert out.returncode == 0, out.stderr
    assert "KEY ('s1', 'pripzn', 0)" in out.stdout


def test_demo_project_opens(qtbot, demo_project):
    from curator_gui.main_window import MainWindow

    def snapshot():
        return {p.relative_to(demo_project): p.read_bytes() for p in sorted(demo_project.rglob("*")) if p.is_file()}

    before = snapshot()
    w = MainWindow()
    qtbot.addWidget(w)
    w.show()
    assert w.open_project(demo_project)  # the bundled demo itself: opening must write nothing
    s1 = w.tree.topLevelItem(0)
    assert s1.childCount() == len(w.project.clip_names("s1"))
    assert w.session.doc.kind == "annotation"
    w.close()
    assert snapshot() == before


def test_strip_and_tree_clicks_navigate(window, qtbot):
    s = window.session
    strip = window.strip
    rect = strip.visualRect(strip.strip_model.index(2))
    qtbot.mouseClick(strip.viewport(), Qt.MouseButton.LeftButton, pos=rect.center())
    assert s.key == FrameKey("s1", "pripzn", 2)
    item = window.tree.topLevelItem(0).child(1)  # s1 / swwv9a
    rect = window.tree.visualItemRect(item)
    qtbot.mouseClick(window.tree.viewport(), Qt.MouseButton.LeftButton, pos=rect.center())
    assert s.key == FrameKey("s1", "swwv9a", 0)
    assert window.strip.strip_model.clip == "swwv9a"


def test_right_drag_pans_and_ctrl_click_toggles(window, qtbot):
    view, s = view_of(window), window.session
    view.zoom(3.0)
    c0 = view.mapToScene(view.viewport().rect().center())
    vp = view.viewport()
    p = vp.rect().center()
    qtbot.mousePress(vp, Qt.MouseButton.RightButton, pos=p)
    qtbot.mouseMove(vp, p + QPoint(40, 0))
    qtbot.mouseRelease(vp, Qt.MouseButton.RightButton, pos=p + QPoint(40, 0))
    c1 = view.mapToScene(view.viewport().rect().center())
    assert c1.x() == pytest.approx(c0.x() - 40 / scale(view), abs=1.0)  # the image followed the mouse
    s.select([1])
    qtbot.mouseClick(vp, Qt.MouseButton.LeftButton, Qt.KeyboardModifier.ControlModifier, view.viewport_pos_of(30))
    assert s.doc.selection == {1, 30}
    assert window.undo_stack.count() == 0  # selecting is not an edit


def test_a_failed_save_is_a_dialog_and_the_view_shows_the_disk(window, qtbot, monkeypatch):
    from aamcore.errors import ProjectError
    from curator_gui import errors

    view, s = view_of(window), window.session
    before = s.doc.points.copy()

    def broken(*a, **k):
        raise ProjectError("annotations/s1/pripzn/00000.pts: disk full")

    monkeypatch.setattr(window.project, "set_annotation", broken)
    start = view.viewport_pos_of(30)
    drag(qtbot, view, start, start + QPoint(10, 0))
    qtbot.waitUntil(lambda: bool(errors.ERRORS_SHOWN), timeout=2000)
    assert "disk full" in errors.ERRORS_SHOWN[0]
    np.testing.assert_allclose(s.doc.points, before)  # what is shown is what is saved


def test_window_layout_is_remembered(qtbot, project_dir, gui_settings):
    from curator_gui.main_window import MainWindow

    w = MainWindow()
    qtbot.addWidget(w)
    w.show()
    w.open_project(project_dir)
    w.resize(1100, 560)
    w.show_step(1)
    w.close()
    w2 = MainWindow()
    qtbot.addWidget(w2)
    w2.show()
    # Not compared as sizes: offscreen, restoreGeometry clamps them to an 800x600 virtual screen.
    assert w2.restoreGeometry(w2.settings.value("window/geometry"))
    assert w2.restoreState(w2.settings.value("window/state"))
    assert w2.current_step() is w2.steps[1]
    w2.close()


def test_refresh_picks_up_tracks_written_behind_the_gui(window, ref):
    from gui_data import save_points_track

    s = window.session
    s.goto(("s1", "pripzn", 40))
    assert s.doc.kind == "none"
    pts = ref("s1", "pripzn")
    n = len(pts)
    save_points_track(window.project, "s1", "pripzn", pts, np.zeros(n, bool))
    window.project.set_annotation("s1", "pripzn", 41, pts[41])  # e.g. by the CLI
    window.refresh_project_state()
    assert s.doc.kind == "tracked"
    assert window.strip.strip_model.states[40] == "tracked"
    assert window.strip.strip_model.states[41] == "annotated"
    assert window.tree.topLevelItem(0).child(0).text(1) == "4 / 75"


def test_real_suggestion_from_the_library(window, qtbot):
    """The actual ``aamcore.steps.landmarks.suggest_landmarks`` (no model here: a detection)."""
    view, s = view_of(window), window.session
    s.goto(("s23", "priazn", 3))
    assert s.doc.kind == "none"
    qtbot.keyClick(view, Qt.Key.Key_S)
    assert window.activity.tasks  # progress shows in the status bar while it runs
    qtbot.waitUntil(lambda: s.doc.kind == "suggestion", timeout=60000)
    assert s.doc.source in ("detector", "aam", "previous") and 0.0 <= s.doc.confidence <= 1.0
    assert s.doc.points.shape == (68, 2)
    qtbot.waitUntil(lambda: not window.activity.tasks or "Decoding" in window.progress_label.text(), timeout=20000)
    qtbot.keyClick(view, Qt.Key.Key_Return)
    assert disk(window, s.key) is not None and s.doc.kind == "annotation"


def test_overlapping_background_tasks_each_show_until_done(window):
    a = window.activity
    t1 = a.begin("Decoding x")
    t2 = a.begin("Suggesting")
    assert window.progress_label.text().startswith("Suggesting")
    a.end(t1)  # the first ending does not hide the second
    assert window.progress_label.text().startswith("Suggesting") and not window.progress.isHidden()
    a.end(t2)
    assert "Suggesting" not in window.progress_label.text()


def test_steps_are_built_on_first_use(window):
    from curator_gui.steps import STEP_CLASSES

    later = len(STEP_CLASSES) - 1
    assert not window.steps.is_built(later)  # opening a project builds only the page shown
    window.show_step(later)
    assert window.steps.is_built(later) and window.current_step() is window.steps[later]


def test_esc_cancels_a_drag_and_a_frame_change_drops_it(window, qtbot):
    view, s = view_of(window), window.session
    key = s.key
    before = disk(window, key)
    vp = view.viewport()
    start = view.viewport_pos_of(30)
    qtbot.mousePress(vp, Qt.MouseButton.LeftButton, pos=start)
    qtbot.mouseMove(vp, start + QPoint(25, 0))
    assert s.doc.points[30][0] > before[30][0]  # live preview
    qtbot.keyClick(view, Qt.Key.Key_Escape)
    np.testing.assert_allclose(s.doc.points, before, atol=1e-3)
    qtbot.mouseRelease(vp, Qt.MouseButton.LeftButton, pos=start + QPoint(25, 0))
    np.testing.assert_allclose(disk(window, key), before, atol=1e-3)
    assert window.undo_stack.count() == 0
    # A frame change in the middle of a drag: nothing lands on either frame.
    qtbot.mousePress(vp, Qt.MouseButton.LeftButton, pos=start)
    qtbot.mouseMove(vp, start + QPoint(25, 0))
    s.goto(("s1", "pripzn", 5))
    qtbot.mouseRelease(vp, Qt.MouseButton.LeftButton, pos=start + QPoint(25, 0))
    assert window.undo_stack.count() == 0
    np.testing.assert_allclose(disk(window, key), before, atol=1e-3)


def test_history_view_jumps_back_with_autosave(window, qtbot, ref):
    s = window.session
    s.goto(("s1", "pripzn", 3))
    s.copy_previous()
    s.goto(("s1", "pripzn", 4))
    s.copy_previous()
    assert window.history.model().rowCount() == 3  # "Project opened" + two edits
    window.undo_stack.setIndex(0)  # what a click on "Project opened" does
    assert disk(window, FrameKey("s1", "pripzn", 3)) is None
    assert disk(window, FrameKey("s1", "pripzn", 4)) is None
    window.undo_stack.setIndex(2)
    np.testing.assert_allclose(disk(window, FrameKey("s1", "pripzn", 4)), ref("s1", "pripzn")[0], atol=1e-3)


def test_open_through_the_menu_and_the_recent_list(qtbot, project_dir, monkeypatch):
    from PySide6.QtWidgets import QFileDialog

    from curator_gui.main_window import MainWindow

    w = MainWindow()
    qtbot.addWidget(w)
    w.show()
    assert w.pages.currentWidget() is w.welcome and not w.toolbar.isVisible()
    monkeypatch.setattr(QFileDialog, "getExistingDirectory", lambda *a, **k: str(project_dir))
    w.act_open.trigger()  # File > Open project... (Ctrl+O)
    assert w.project is not None and w.project.root == project_dir
    w.act_close.trigger()
    assert w.project is None and w.pages.currentWidget() is w.welcome
    recent = w.recent_menu.actions()
    assert recent and recent[0].text() == str(project_dir.resolve())
    recent[0].trigger()  # File > Open recent
    assert w.project is not None
    w.close()


def test_a_long_status_message_is_whole_in_the_tooltip(window, qtbot):
    # Beside the frame counter and the activity, long messages were cut at the bar's edge.
    sb = window.statusBar()
    text = "Model of d0person rebuilt from 11 frames; 0 of 78 frames lost (2 s) " * 3
    sb.showMessage(text, 5000)
    assert sb.toolTip() == text
    sb.clearMessage()
    assert sb.toolTip() == ""


def test_a_refused_new_project_comes_back_filled_in(qtbot, tmp_path, project_dir):
    # The review: a folder holding a project already (or a file that is no video) closed the
    # form behind an error box; File > New project then started from empty fields.
    from PySide6.QtCore import Qt, QTimer
    from PySide6.QtWidgets import QApplication, QDialogButtonBox

    from curator_gui import errors
    from curator_gui.main_window import MainWindow
    from curator_gui.new_project_dialog import NewProjectDialog

    w = MainWindow()
    qtbot.addWidget(w)
    w.show()
    videos = [repo_data.clip_path("s1", "bbaf2n")], [repo_data.clip_path("s23", "priazn")]
    seen = []

    def fill():
        dlg = QApplication.activeModalWidget()
        if not isinstance(dlg, NewProjectDialog):  # not shown (again) yet
            QTimer.singleShot(30, fill)
            return
        seen.append({"error": dlg.error.text(), "folder": dlg.folder.text(), "source": dlg.source.files()})
        if len(seen) == 1:  # the first time: fill it in and create, into a folder that holds a project
            dlg.folder.setText(str(project_dir))
            dlg.source.add_files(videos[0])
            dlg.target.add_files(videos[1])
            ok = dlg.findChild(QDialogButtonBox).button(QDialogButtonBox.StandardButton.Ok)
            qtbot.mouseClick(ok, Qt.MouseButton.LeftButton)
            QTimer.singleShot(30, fill)
        else:
            seen[-1]["done"] = True
            dlg.reject()

    QTimer.singleShot(30, fill)
    w.new_project()
    qtbot.waitUntil(lambda: len(seen) == 2 and seen[1].get("done"), timeout=60_000)
    again = seen[1]
    assert again["folder"] == str(project_dir) and again["source"] == videos[0]
    assert "exists" in again["error"] or "already" in again["error"], again["error"]
    assert errors.ERRORS_SHOWN == [] and w.project is None
    w.close()


def test_closing_the_project_clears_the_status_bar(window, qtbot):
    # After File > Close project the status bar still named the closed project's frame.
    assert "of" in window.frame_status.text()
    window.act_close.trigger()
    assert window.project is None and window.frame_status.text() == ""


def test_the_history_opens_beside_the_project_panel_not_over_the_editor(window, qtbot):
    # Docked on the right, View > History took its width from the editor and squeezed the
    # Model in the loop panel ("Su...", "Predict...") at 1024 px.
    w = window
    w.resize(1000, 650)
    qtbot.wait(50)
    view = w.steps[0].view
    before = view.width()
    w.history_dock.toggleViewAction().trigger()
    qtbot.waitUntil(lambda: w.history_dock.isVisible(), timeout=5_000)
    qtbot.wait(50)
    assert w.dockWidgetArea(w.history_dock) == w.dockWidgetArea(w.side_dock)
    assert abs(view.width() - before) <= 2, (before, view.width())
    assert not w.history_dock.visibleRegion().isEmpty()  # its tab is the one shown


def test_the_help_menu_has_the_guide_and_about(window, qtbot, monkeypatch):
    # The review: the Help menu had one entry, greyed out outside the Landmarks step.
    from PySide6.QtGui import QDesktopServices

    from curator_gui import errors

    help_menu = next(a.menu() for a in window.menuBar().actions() if a.text() == "&Help")
    names = [a.text() for a in help_menu.actions() if not a.isSeparator()]
    assert "User guide" in names and "About AAM Curator" in names
    window.show_step(3)  # in any step
    assert window.act_guide.isEnabled() and window.act_about.isEnabled()
    opened = []
    monkeypatch.setattr(QDesktopServices, "openUrl", lambda url: opened.append(url.toLocalFile()) or True)
    window.act_guide.trigger()
    assert len(opened) == 1 and opened[0].endswith("docs/GUI.md") and Path(opened[0]).is_file()
    window.act_about.trigger()
    about = errors.INFOS_SHOWN[-1]
    assert about.startswith("AAM Curator ") and "Asthana" in about and "Parametric Correspondence" in about


def test_a_frame_slider_jumps_to_the_frame_clicked(qtbot):
    """A GUI review: a click on the Preview's slider at frame 40 moved it 10 frames (a page)."""
    from PySide6.QtCore import QPoint, Qt

    from curator_gui.widgets.tools import FrameSlider

    s = FrameSlider()
    qtbot.addWidget(s)
    s.setRange(0, 74)
    s.resize(400, 24)
    s.show()
    qtbot.waitExposed(s)
    moved = []
    s.sliderMoved.connect(moved.append)
    qtbot.mouseClick(s, Qt.MouseButton.LeftButton, pos=QPoint(300, 12))
    assert abs(s.value() - round(74 * 300 / 400)) <= 3, s.value()
    assert moved and moved[0] == s.value()  # the audio follows as it does for a drag
    qtbot.mouseClick(s, Qt.MouseButton.LeftButton, pos=QPoint(40, 12))
    assert abs(s.value() - round(74 * 40 / 400)) <= 3, s.value()


def test_a_project_open_in_another_window_is_said_before_it_opens_again(qtbot, project_dir):
    """A GUI review: the same project opened in a second window without a word; two undo
    histories over one project, one can undo over the other's edits."""
    from curator_gui import errors
    from curator_gui.main_window import MainWindow

    first, second = MainWindow(), MainWindow()
    for w in (first, second):
        qtbot.addWidget(w)
    assert first.open_project(project_dir) and not errors.QUESTIONS_ASKED
    errors.ANSWERS[:] = [False]  # Cancel
    assert not second.open_project(project_dir)
    assert "is open in another AAM Curator window" in errors.QUESTIONS_ASKED[-1]
    assert f"PID {os.getpid()}" in errors.QUESTIONS_ASKED[-1] and second.project is None
    errors.ANSWERS[:] = [True]  # Open it here too
    assert second.open_project(project_dir) and second.project is not None
    # Closed in the first window, it opens in another without a question.
    first.close_project()
    second.close_project()
    third = MainWindow()
    qtbot.addWidget(third)
    n = len(errors.QUESTIONS_ASKED)
    assert third.open_project(project_dir) and len(errors.QUESTIONS_ASKED) == n
    # Opening it again in the same window asks nothing either.
    assert third.open_project(project_dir) and len(errors.QUESTIONS_ASKED) == n
    third.close_project()
    # A copy under another folder name shows both names (a review read the original's
    # name over its copy).
    copy = repo_data.copy_project(project_dir, project_dir.parent / "copy of proj")
    assert third.open_project(copy)
    assert third.project.name == "proj" and third.windowTitle() == "proj (copy of proj) - AAM Curator"
    third.close_project()
