"""The model in the loop, driven through the window (issue 16): suggested frames, a
prediction corrected by a drag, a background rebuild and re-track (cancelled by the next
edit), the strip coloured by fit quality, and "Next frame to check" landing on the worst
frame, all without an event-loop stall over 100 ms (measured by a timer)."""

from __future__ import annotations

import os
import time

import numpy as np
import pytest
from PySide6.QtCore import QPoint, QPointF, Qt, QTimer

import repo_data
from aamcore.io.landmarks.formats import read_pts
from aamcore.project.project import Project
from aamcore.steps.landmarks import review_frames
from curator_gui.model.store import FrameKey


class StallMeter:
    """A 10 ms timer on the UI thread: the longest gap between its ticks is the longest
    time the event loop was blocked.

    Each gap is measured twice: in wall-clock time and in CPU time of the UI thread
    (``time.thread_time``).  The CPU time is what the editor's own work blocked the loop
    for; the wall time adds the scheduler's delays on a shared machine (load 6-8 on these
    2 cores while other jobs run gave 60-300 ms gaps with the UI thread idle), so the
    wall limit is 100 ms times the load per core when that exceeds 1.
    """

    def __init__(self):
        self.timer = QTimer()
        self.timer.setInterval(10)
        self.timer.timeout.connect(self._tick)
        self.last = None
        self.last_cpu = None
        self.worst_cpu = 0.0
        self.worst = 0.0
        self.where = ""
        self.label = "start"
        self.gaps: list = []

    def _tick(self):
        now, cpu = time.perf_counter(), time.thread_time()
        if self.last_cpu is not None:
            self.worst_cpu = max(self.worst_cpu, cpu - self.last_cpu)
        self.last_cpu = cpu
        if self.last is not None and now - self.last > 0.05:
            self.gaps.append((round((now - self.last) * 1000), self.label))
        if self.last is not None and now - self.last > self.worst:
            self.worst, self.where = now - self.last, self.label
        self.last = now

    def start(self):
        self.last = self.last_cpu = None
        self.timer.start()

    def pause(self):
        """Around the test's own synchronous checks (they block the loop, the GUI does not)."""
        self.timer.stop()
        self.last = self.last_cpu = None


def disk(project, key):
    path = project.annotation_path(*key)
    return read_pts(path) if path.exists() else None


@pytest.fixture
def fresh_window(qtbot, tmp_path):
    """A window on a new project: s1 with two clips and no landmarks at all."""
    from curator_gui.main_window import MainWindow

    root = tmp_path / "fresh"
    Project.create(root, source=("s1", [repo_data.clip_path("s1", "pripzn"), repo_data.clip_path("s1", "swwv9a")]),
                   target=("s23", [repo_data.clip_path("s23", "priazn")]), link=True)
    w = MainWindow()
    qtbot.addWidget(w)
    w.resize(1280, 820)
    w.show()
    assert w.open_project(root)
    qtbot.waitExposed(w)
    yield w
    w.close()


def drag_point(qtbot, view, index, target):
    """Drag point ``index`` with the mouse to image position ``target``."""
    vp = view.viewport()
    start = view.viewport_pos_of(index)
    end = view.mapFromScene(QPointF(float(target[0]), float(target[1])))
    qtbot.mousePress(vp, Qt.MouseButton.LeftButton, Qt.KeyboardModifier.NoModifier, start)
    for k in range(1, 5):
        qtbot.mouseMove(vp, start + (end - start) * (k / 4))
    qtbot.mouseRelease(vp, Qt.MouseButton.LeftButton, Qt.KeyboardModifier.NoModifier, end)


def test_the_model_in_the_loop(fresh_window, qtbot, ref):
    w = fresh_window
    step = w.steps[0]
    s, view, loop = w.session, step.view, step.loop
    loop.timer.setInterval(50)
    meter = StallMeter()
    meter.start()

    # 1. suggested frames for a subject with no model
    meter.label = "suggest frames"
    qtbot.mouseClick(step.suggest_button, Qt.MouseButton.LeftButton)
    qtbot.waitUntil(lambda: step.suggested_list.count() == 8, timeout=120000)
    keys = [FrameKey(*step.suggested_list.item(i).data(Qt.ItemDataRole.UserRole)) for i in range(8)]
    assert len(set(keys)) == 8 and {k.clip for k in keys} == {"pripzn", "swwv9a"}

    # 2. a prediction shown on moving to the frame, corrected by a drag
    meter.label = "first prediction"
    item = step.suggested_list.item(0)
    qtbot.mouseClick(step.suggested_list.viewport(), Qt.MouseButton.LeftButton,
                     pos=step.suggested_list.visualItemRect(item).center())
    assert s.key == keys[0]
    qtbot.waitUntil(lambda: s.doc.kind == "suggestion", timeout=60000)
    truth = ref("s1", keys[0].clip)[keys[0].index]
    qtbot.waitUntil(lambda: view.viewport_pos_of(8) != QPoint(), timeout=5000)
    meter.label = "drag"
    drag_point(qtbot, view, 8, truth[8])
    assert s.doc.kind == "annotation"
    saved = disk(s.project, keys[0])
    assert np.linalg.norm(saved[8] - truth[8]) < 1.0  # where the mouse put it
    assert step.suggested_list.item(0).text().startswith("\u2713")
    assert step.loop_label.text().startswith("1 annotated frame of s1")
    # Undo takes the annotation away, and the tick and the count with it; redo puts them back.
    meter.label = "undo, redo"
    qtbot.keyClick(view, Qt.Key.Key_Z, Qt.KeyboardModifier.ControlModifier)
    assert disk(s.project, keys[0]) is None
    assert step.suggested_list.item(0).text().startswith("\u2022")
    assert step.loop_label.text().startswith("0 annotated frames of s1")
    qtbot.keyClick(view, Qt.Key.Key_Z, Qt.KeyboardModifier.ControlModifier | Qt.KeyboardModifier.ShiftModifier)
    assert disk(s.project, keys[0]) is not None
    assert step.suggested_list.item(0).text().startswith("\u2713")
    assert step.loop_label.text().startswith("1 annotated frame of s1")

    # 3. more frames: each one predicted, then put right (the editor's own verbs)
    for k in keys[1:5]:
        meter.label = f"predict {k}"
        qtbot.keyClick(view, Qt.Key.Key_G)  # the next suggested frame
        assert s.key == k
        qtbot.waitUntil(lambda: s.doc.kind == "suggestion", timeout=60000)
        assert s.doc.source in ("flow", "detector", "aam")
        s.move_points(list(range(68)), ref("s1", k.clip)[k.index])
    assert len(s.project.annotated_frames("s1")) == 5

    # 4. the background rebuild starts by itself; the next edit cancels it; it starts again.
    # What it writes is the editor's own: never "reloaded what another program changed".
    reloads = []
    w.watcher.files_changed.connect(lambda: reloads.append("files"))
    w.watcher.manifest_changed.connect(lambda: reloads.append("manifest"))
    meter.label = "rebuild"
    qtbot.waitUntil(lambda: loop.running, timeout=10000)
    meter.label = "edit during the rebuild"
    s.move_points([30], [ref("s1", keys[4].clip)[keys[4].index][30] + 0.5])
    assert loop.cancelled == 1 and not loop.running
    meter.label = "rebuild again"
    orig = step._on_rebuilt

    def timed(result):
        meter.label = "rebuilt handler"
        orig(result)
        meter.label = "after rebuilt"

    loop.rebuilt.disconnect(step._on_rebuilt)
    loop.rebuilt.connect(timed)
    qtbot.waitUntil(lambda: loop.runs == 1, timeout=300000)
    assert "rebuilt from 5 frames" in step.loop_label.text()
    assert s.project.model_path("s1").exists()
    qtbot.wait(1000)  # longer than the watcher's settle time
    assert reloads == [] and "another program" not in w.statusBar().currentMessage()

    # 5. the strip shows fit quality, and Next frame to check lands on the worst frame
    meter.label = "check"
    worst = review_frames(s.project, "s1")[0]
    qtbot.mouseClick(step.check_button, Qt.MouseButton.LeftButton)
    assert s.key == FrameKey("s1", worst["clip"], worst["frame"])
    assert s.doc.kind in ("tracked", "none")
    m = w.strip.strip_model
    qtbot.waitUntil(lambda: m.clip == worst["clip"], timeout=5000)
    q = m.data(m.index(worst["frame"]), m.QualityRole)
    assert q is not None and (q[1] or q[0] == pytest.approx(worst["score"]))
    # promoting the corrected tracked frame makes it an annotation
    if s.doc.kind == "tracked":
        meter.label = "promote"
        drag_point(qtbot, view, 57, ref("s1", worst["clip"])[worst["frame"]][57])
        assert s.doc.kind == "annotation" and disk(s.project, s.key) is not None
    meter.pause()
    load = max(1.0, os.getloadavg()[0] / (os.cpu_count() or 1))
    print(f"\nlongest event-loop gap {meter.worst * 1000:.0f} ms ({meter.where}), UI-thread CPU in a gap at most "
          f"{meter.worst_cpu * 1000:.0f} ms, load per core {load:.1f}")
    assert meter.worst_cpu < 0.100, f"the editor's own work blocked the loop {meter.worst_cpu * 1000:.0f} ms"
    assert meter.worst < 0.100 * load, (f"the event loop stalled {meter.worst * 1000:.0f} ms during {meter.where} "
                                 f"(gaps over 50 ms: {meter.gaps})")

    # 6. the panel follows the subject shown: s23 has no suggested frames and its own count;
    # back on s1 its list and its line are there again (it kept the other subject's). After the
    # timed stages: the first frames after a clip switch wait for its decode (docs/GUI.md).
    def click_clip(subject, clip):
        tree = w.tree
        item = tree._items[(subject, clip)]
        qtbot.mouseClick(tree.viewport(), Qt.MouseButton.LeftButton, pos=tree.visualItemRect(item).center())
        assert s.key.subject == subject

    click_clip("s23", "priazn")
    assert step.suggested_list.count() == 0 and step.loop_label.text().startswith("0 annotated frames of s23")
    click_clip("s1", keys[0].clip)
    assert [FrameKey(*step.suggested_list.item(i).data(Qt.ItemDataRole.UserRole)) for i in range(8)] == keys
    n = len(s.project.annotated_frames("s1"))
    assert step.loop_label.text() == f"{n} annotated frames of s1; its model is built"


def test_handle_scales_and_rotates_and_double_click_selects_a_part(window, qtbot):
    step = window.steps[0]
    s, view = window.session, step.view
    s.goto(("s1", "pripzn", 5))
    before = s.doc.points.copy()
    vp = view.viewport()
    qtbot.mouseDClick(vp, Qt.MouseButton.LeftButton, Qt.KeyboardModifier.NoModifier, view.viewport_pos_of(50))
    assert s.doc.selection == set(range(48, 68))  # the mouth
    h = view.handle_viewport_pos()
    assert h is not None
    c = view.mapFromScene(QPointF(*before[48:68].mean(0)))
    end = c + (h - c) * 1.2  # 20 % farther from the centre, same direction: scale only
    qtbot.mousePress(vp, Qt.MouseButton.LeftButton, Qt.KeyboardModifier.NoModifier, h)
    for k in range(1, 5):
        qtbot.mouseMove(vp, h + (end - h) * (k / 4))
    qtbot.mouseRelease(vp, Qt.MouseButton.LeftButton, Qt.KeyboardModifier.NoModifier, end)
    after = disk(s.project, s.key)
    np.testing.assert_allclose(after[:48], before[:48], atol=1e-3)  # only the mouth
    np.testing.assert_allclose(after[48:68].mean(0), before[48:68].mean(0), atol=0.5)
    r0 = np.linalg.norm(before[48:68] - before[48:68].mean(0), axis=1).mean()
    r1 = np.linalg.norm(after[48:68] - before[48:68].mean(0), axis=1).mean()
    assert 1.1 < r1 / r0 < 1.3
    qtbot.keyClick(view, Qt.Key.Key_Z, Qt.KeyboardModifier.ControlModifier)
    np.testing.assert_allclose(disk(s.project, s.key), before, atol=1e-3)  # one undo step
    qtbot.keyClick(view, Qt.Key.Key_J)
    assert s.doc.selection == set(range(17))


def test_suggest_on_an_annotated_frame_asks_in_a_dialog(window, qtbot, monkeypatch, ref):
    from types import SimpleNamespace

    from PySide6.QtWidgets import QMessageBox

    import curator_gui.main_window as mw

    def fake_suggest(project, subject, clip, index, image=None):
        return SimpleNamespace(points=ref(subject, clip)[index] + 2.0, confidence=0.9, kind="aam")

    monkeypatch.setattr(mw, "suggest_landmarks", fake_suggest)
    step, s = window.steps[0], window.session
    s.goto(("s1", "pripzn", 5))
    hand = disk(s.project, s.key).copy()
    for answer in (QMessageBox.StandardButton.No, QMessageBox.StandardButton.Yes):
        step.confirm_box = None
        window.actions["suggest"].trigger()  # the S action (after a dialog the key may go to it)
        qtbot.waitUntil(lambda: getattr(step, "confirm_box", None) is not None and step.confirm_box.isVisible(),
                        timeout=10000)
        assert "Replace the annotation of pripzn:5" in step.confirm_box.text()
        np.testing.assert_allclose(disk(s.project, s.key), hand, atol=1e-3)  # nothing yet: it asks
        step.confirm_box.button(answer).click()
        qtbot.waitUntil(lambda: not s.busy_suggesting, timeout=5000)
        if answer == QMessageBox.StandardButton.No:
            np.testing.assert_allclose(disk(s.project, s.key), hand, atol=1e-3)
    np.testing.assert_allclose(disk(s.project, s.key), hand + 2.0, atol=1e-3)
