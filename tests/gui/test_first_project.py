"""Issue 14, "Done when": a user's first own project, end to end, through the GUI's own actions.

File > New project from three of the demo's videos copied out alone (no landmarks),
then: Suggest (S) and drags onto the demo's reference positions on five frames per
subject, Build models and track clips, Choose N automatically, Train and evaluate,
Preview, Export; the exported video decodes.  On the way, every disabled action
and every message names the next action in GUI terms (never a command line).
"""

from __future__ import annotations

import shutil
import time

import numpy as np
from PySide6.QtCore import QPoint, Qt, QTimer
from PySide6.QtWidgets import QApplication, QFileDialog, QPushButton

import repo_data
from curator_gui import errors

LEFT = Qt.MouseButton.LeftButton
SLOW = 120_000
#: The frames annotated by hand: mouth shut, opening, open, closing (variety in both face parts).
FRAMES = {("s1", "pripzn"): (0, 18, 34, 50, 66), ("s23", "priazn"): (2, 20, 36, 52, 68)}


def click(qtbot, widget):
    assert widget.isEnabled(), f"{widget.text()} is disabled: {widget.toolTip()}"
    qtbot.mouseClick(widget, LEFT)


def names_next_action(text: str) -> bool:
    """A message names what to do in the GUI, not on the command line."""
    actions = ("Landmarks step", "Build models and track clips", "Correspondences step", "Choose N automatically",
               "Train and evaluate", "Train step", "Reference step", "Locate file")
    return "aamcore" not in text and any(a in text for a in actions)


def drag(qtbot, view, start: QPoint, end: QPoint):
    vp = view.viewport()
    qtbot.mousePress(vp, LEFT, Qt.KeyboardModifier.NoModifier, start)
    qtbot.mouseMove(vp, (start + end) / 2)
    qtbot.mouseMove(vp, end)
    qtbot.mouseRelease(vp, LEFT, Qt.KeyboardModifier.NoModifier, end)


def place_points(qtbot, window, target: np.ndarray) -> None:
    """Drag every point of the frame shown onto ``target`` (68, 2), as a user would.

    A point already placed may lie on top of one still to move (inner and outer lip
    corners nearly coincide); then the one on top is dragged aside first and put back.
    """
    view, s = window.steps[0].view, window.session

    def pos(p):
        return view.mapFromScene(*map(float, p))

    for _ in range(3):
        todo = [i for i in range(68) if np.abs(s.doc.points[i] - target[i]).max() > 0.75]
        if not todo:
            return
        for i in todo:
            start = view.viewport_pos_of(i)
            top = view.point_at(start)
            if top != i and top >= 0:  # another point covers this one: move it aside for a moment
                aside = view.viewport_pos_of(top) + QPoint(40, 40)
                drag(qtbot, view, view.viewport_pos_of(top), aside)
                drag(qtbot, view, view.viewport_pos_of(i), pos(target[i]))
                drag(qtbot, view, view.viewport_pos_of(top), pos(target[top]))
            elif top == i:
                drag(qtbot, view, start, pos(target[i]))


def test_a_first_project_from_videos_alone(qtbot, tmp_path, monkeypatch):
    t0 = time.perf_counter()
    from curator_gui.main_window import MainWindow

    videos = tmp_path / "my videos"
    for sub in ("source", "target"):
        (videos / sub).mkdir(parents=True)
    src = [shutil.copy(repo_data.clip_path("s1", c), videos / "source") for c in ("pripzn", "swwv9a")]
    tgt = [shutil.copy(repo_data.clip_path("s23", "priazn"), videos / "target")]

    w = MainWindow()
    qtbot.addWidget(w)
    w.resize(1280, 820)
    w.show()
    qtbot.waitExposed(w)

    # ---- File > New project: the dialog filled in with the keyboard and its own buttons.
    chosen = iter([src, tgt])
    monkeypatch.setattr(QFileDialog, "getOpenFileNames", lambda *a, **k: ([str(p) for p in next(chosen)], ""))
    folder = tmp_path / "first project"

    def fill():
        dlg = QApplication.activeModalWidget()
        assert dlg is not None and dlg.windowTitle() == "New project"
        qtbot.keyClicks(dlg.folder, str(folder))
        for box, name in ((dlg.source, "s1"), (dlg.target, "s23")):
            box.name.selectAll()
            qtbot.keyClicks(box.name, name)
            add = next(b for b in box.findChildren(QPushButton) if b.text() == "Add videos...")
            qtbot.mouseClick(add, LEFT)
        ok = next(b for b in dlg.findChildren(QPushButton) if b.text() == "Create project")
        qtbot.mouseClick(ok, LEFT)

    QTimer.singleShot(0, fill)
    file_menu = w.menuBar().actions()[0].menu()
    next(a for a in file_menu.actions() if a.text() == "New project...").trigger()
    qtbot.waitUntil(lambda: w.project is not None, timeout=20_000)
    pr = w.project
    # The editor's keys are window shortcuts: as for a user, the window is active again once the dialog closed.
    w.activateWindow()
    qtbot.waitUntil(lambda: QApplication.activeWindow() is w, timeout=5_000)
    assert pr.root == folder and pr.clip_names("s1") == ["pripzn", "swwv9a"] and not pr.annotated_frames("s1")

    # ---- Before any landmark: every later step says what it needs, naming the next action.
    assert not w.act_build.isEnabled() and names_next_action(w.act_build.toolTip())
    for key in ("reference", "correspondences", "train", "export"):
        step = w.steps[[s.key for s in w.steps].index(key)]
        w.show_step([s.key for s in w.steps].index(key))
        texts = [b.toolTip() for b in step.findChildren(QPushButton) if not b.isEnabled() and b.toolTip()]
        texts += [lab.text() for lab in (getattr(step, "needs", None), getattr(step, "missing", None)) if lab]
        blocked = [t for t in texts if t.startswith(("Needs: ", "Not yet: ", "s1", "s23"))]
        assert blocked and all(names_next_action(t) for t in blocked), (key, blocked)
    w.show_step(0)

    # ---- Landmarks: S (suggest), then drag each point onto the reference position.
    view = w.steps[0].view
    for (subject, clip), frames in FRAMES.items():
        ref = repo_data.reference(subject, clip)
        for n, i in enumerate(frames):
            w.tree.show_clip(subject, clip)
            item = w.tree._items[(subject, clip)]
            qtbot.mouseClick(w.tree.viewport(), LEFT, pos=w.tree.visualItemRect(item).center())
            qtbot.waitUntil(lambda s=subject, c=clip: w.session.key[:2] == (s, c), timeout=5_000)
            w.strip.scrollTo(w.strip.strip_model.index(i))
            qtbot.mouseClick(w.strip.viewport(), LEFT, pos=w.strip.visualRect(w.strip.strip_model.index(i)).center())
            assert w.session.key.index == i
            # S, as typed: the shortcut needs the window active (a point's tooltip may have taken that).
            w.activateWindow()
            qtbot.waitUntil(lambda: QApplication.activeWindow() is w, timeout=5_000)
            view.setFocus()
            qtbot.keyClick(view, Qt.Key.Key_S)
            qtbot.waitUntil(lambda: w.session.doc.kind == "suggestion" or bool(errors.ERRORS_SHOWN), timeout=20_000)
            assert not errors.ERRORS_SHOWN, errors.ERRORS_SHOWN
            view.fit_to_face()
            place_points(qtbot, w, ref[i])
            assert w.session.doc.kind == "annotation"
            np.testing.assert_allclose(pr.annotation(subject, clip, i), ref[i], atol=1.0)
            if subject == "s1" and n == 2:  # three of five: the build says how many more
                qtbot.waitUntil(lambda: "annotate 2 more" in w.act_build.toolTip(), timeout=5_000)
                assert names_next_action(w.act_build.toolTip())
    t_annotate = time.perf_counter() - t0

    # ---- Reference step: Build models and track clips (its own action, progress in the status bar).
    rs = w.steps[1]
    w.show_step(1)
    qtbot.waitUntil(lambda: rs.prepare_button.isEnabled(), timeout=5_000)
    click(qtbot, rs.prepare_button)
    assert w.build_worker is not None and w.progress.isVisible()
    qtbot.waitUntil(lambda: w.build_worker is None, timeout=SLOW)
    assert errors.ERRORS_SHOWN == [], errors.ERRORS_SHOWN
    st = w.status
    assert all(s.model and s.all_tracked for s in st.subjects), w.status_panel.text()
    lost = {(c.subject, c.clip): c.lost for s in st.subjects for c in s.clips}
    for (s, c), n in lost.items():  # lost frames are shown where the clip is listed
        assert (f"· {n} lost" in w.tree._items[(s, c)].text(1)) == (n > 0)
    assert all(n < 75 for n in lost.values()), lost
    qtbot.waitUntil(lambda: all(p.data is not None for p in rs.panels), timeout=SLOW)
    t_build = time.perf_counter() - t0

    # ---- Correspondences: SSIM, then Choose N automatically.
    cs = w.steps[2]
    w.show_step(2)
    qtbot.waitUntil(lambda: cs.cands is not None, timeout=SLOW)
    cs.n_spin.setValue(30)
    click(qtbot, cs.auto_button)
    qtbot.waitUntil(lambda: not cs.job.busy and len(cs.pairs) > 0, timeout=SLOW)
    assert len(cs.pairs) >= 3 and w.status.pairs == len(cs.pairs)

    # ---- Train: ridge (quick), with its leave-one-out errors.
    ts = w.steps[3]
    w.show_step(3)
    for m in ("theobald", "sparse"):
        if ts.checks[m].isChecked():
            ts.checks[m].click()
    click(qtbot, ts.train_button)
    qtbot.waitUntil(lambda: not ts.job.busy, timeout=SLOW)
    assert errors.ERRORS_SHOWN == [], errors.ERRORS_SHOWN
    assert "ridge" in w.status.mappings
    t_train = time.perf_counter() - t0

    # ---- Preview: the unseen clip onto the target's clip, then Export.
    ps = w.steps[4]
    w.show_step(4)
    assert ps.clip_box.currentData() == "swwv9a"  # unseen first
    qtbot.waitUntil(lambda: ps.result_view.image() is not None, timeout=SLOW)
    assert not ps.missing.text().startswith("Needs: "), ps.missing.text()
    n_lost = lost[("s1", "swwv9a")]
    if n_lost:  # the preview says which frames the tracker lost, and what to do about them
        assert f"{n_lost} of 75 frames lost" in ps.missing.text() and names_next_action(ps.missing.text())
        k = int(np.flatnonzero(w.session.store.track("s1", "swwv9a").lost)[0])
        ps.show_frame(k)
        assert "source lost" in ps.frame_label.text() and "tracker lost this source frame" in ps.frame_label.toolTip()
        assert ps.frame_label.fontMetrics().horizontalAdvance(ps.frame_label.text()) <= ps.frame_label.width()
    click(qtbot, ps.export_button)
    dlg = ps.export_dialog
    out = tmp_path / "exports" / "first.mp4"
    dlg.out_edit.clear()
    qtbot.keyClicks(dlg.out_edit, str(out))
    click(qtbot, dlg.export_button)
    qtbot.waitUntil(lambda: not dlg.job.busy, timeout=SLOW)
    assert dlg.result is not None, dlg.job.label.text()
    if n_lost > 75 // 2:  # mostly lost: the export asked first, naming the next action
        asked = [q for q in errors.QUESTIONS_ASKED if "Export anyway?" in q]
        assert asked and names_next_action(asked[-1]) and "aamcore" not in asked[-1], errors.QUESTIONS_ASKED
    from aamcore.io.video.reader import VideoReader

    with VideoReader(out) as r:
        frames = list(r.iter_frames())
    assert len(frames) == 75 and frames[0].shape == (288, 360, 3) and frames[40].std() > 5
    dlg.close()
    assert errors.ERRORS_SHOWN == [], errors.ERRORS_SHOWN
    total = time.perf_counter() - t0
    print(f"\nfirst project: annotate {t_annotate:.1f} s, build+track {t_build - t_annotate:.1f} s, "
          f"pairs+train {t_train - t_build:.1f} s, total {total:.1f} s; lost {lost}")
    w.close()
