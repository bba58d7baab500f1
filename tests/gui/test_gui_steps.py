"""The workflow after landmarking, driven as a user would: clicks, keys, slider moves.

Reference -> Correspondences -> Train -> Preview -> Export, on a copy of the
prepared demo project (see conftest), offscreen.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from PySide6.QtCore import Qt

from aamcore.project import store
from aamcore.project.project import Project
from aamcore.steps import correspondence
from curator_gui.steps import correspondence_step

LEFT = Qt.MouseButton.LeftButton
SLOW = 120_000  # ms: library work on shared cores


def click(qtbot, widget):
    assert widget.isEnabled(), f"{widget.text() if hasattr(widget, 'text') else widget} is disabled"
    qtbot.mouseClick(widget, LEFT)


# ------------------------------------------------------------------ reference
def choose(qtbot, combo, data):
    """Open ``combo``'s list and click the item whose data is ``data``, as a user would."""
    combo.showPopup()
    view = combo.view()
    qtbot.waitUntil(view.isVisible)
    index = view.model().index(combo.findData(data), 0)
    qtbot.mouseClick(view.viewport(), Qt.MouseButton.LeftButton, pos=view.visualRect(index).center())
    assert combo.currentData() == data


def test_reference_step_preselects_the_suggestion_and_saves_a_choice(demo_window, qtbot, open_step, demo_dir):
    st = open_step(demo_window, "reference")
    src, tgt = st.panels
    qtbot.waitUntil(lambda: all(p.data is not None and p.suggestion is not None for p in st.panels), timeout=SLOW)
    for p, subject in ((src, "s1"), (tgt, "s23")):
        sug = correspondence.suggest_reference(demo_window.project, subject)
        assert p.shown == sug, "the suggestion is preselected"
        assert "suggested" in p.frame_label.text()
        assert demo_window.project.reference_frame(subject) is None  # nothing saved until the user says so
    qtbot.waitUntil(lambda: src.image.image() is not None and tgt.image.image() is not None, timeout=20_000)
    # Six named distances with values, and the EI.
    names = [src.table.item(r, 0).text() for r in range(6)]
    assert names == ["right eye", "left eye", "right brow", "left brow", "mouth width", "mouth opening"]
    assert src.table.item(5, 0).toolTip() == "d6: inner mouth opening"
    # Every name whole in its column on a 1024x700 screen ("inner mouth opening" was cut).
    size = demo_window.size()
    demo_window.resize(1000, 650)
    qtbot.wait(50)
    col = src.table.columnWidth(0)
    assert all(src.table.fontMetrics().horizontalAdvance(n) + 12 <= col for n in names), col
    demo_window.resize(size)
    assert all(float(src.table.item(r, 1).text()) > 0 for r in range(6))
    assert src.ei.image() is not None and src.ei.image().width() == src.data.images.shape[-1]
    # The face, cropped square around its landmarks and drawn with their contours (on a whole HD
    # frame scaled into the panel the points were dots under a pixel).
    img = src.image.image().convertToFormat(src.image.image().Format.Format_RGB888)
    assert img.width() == img.height() == 400
    px = np.frombuffer(bytes(img.constBits()), np.uint8).reshape(img.height(), img.bytesPerLine())
    px = px[:, : 3 * img.width()].reshape(img.height(), img.width(), 3).astype(int)
    green = (px[..., 1] > 170) & (px[..., 0] < 110) & (px[..., 2] < 140)
    assert green.mean() > 0.004, green.mean()  # the 68 points and their lines

    # Choose another source frame with the keyboard on the frame slider, and use it.
    sug = src.shown
    key = Qt.Key.Key_Left if sug[1] > 0 else Qt.Key.Key_Right
    src.slider.setFocus()
    qtbot.keyClick(src.slider, key)
    other = (sug[0], sug[1] - 1 if key == Qt.Key.Key_Left else sug[1] + 1)
    assert src.shown == other and src.spin.value() == other[1]
    click(qtbot, src.use_button)
    assert Project.open(demo_dir).reference_frame("s1") == other
    assert src.badge.text() == f"reference {other[0]}:{other[1]}"
    # The distances are now divided by the new reference's: 1.00 on the reference itself.
    qtbot.waitUntil(lambda: src.data is not None and tuple(src.data.reference) == other, timeout=SLOW)
    assert [src.table.item(r, 2).text() for r in range(6)] == ["1.00"] * 6

    # Another clip through the clip list: the frame chooser follows.
    clips = demo_window.project.clip_names("s1")
    src.clip_box.setCurrentText(clips[-1] if clips[-1] != other[0] else clips[0])
    assert src.shown[0] == src.clip_box.currentText()

    # Back to the suggestion for both, as most users will do.
    click(qtbot, src.suggest_button)
    assert src.shown == sug
    click(qtbot, src.use_button)
    click(qtbot, tgt.use_button)
    p = Project.open(demo_dir)
    assert p.reference_frame("s1") == sug and p.reference_frame("s23") == tgt.suggestion
    assert "Reference frame of s23" in demo_window.statusBar().currentMessage()


# ------------------------------------------------------------------ correspondences
def test_pairs_piled_onto_one_target_frame_are_flagged_in_the_pairs_panel(demo_window, qtbot, open_step):
    st = open_step(demo_window, "correspondences")
    qtbot.waitUntil(lambda: st.cands is not None, timeout=SLOW)
    assert "\u26a0" not in st.pairs_count.text()  # the demo's pairs spread over 34 target frames
    one = st.ssim.target_ids[0]
    free = [fid for fid in st.ssim.source_ids if st.pairs.get(tuple(fid)) is None][:60]
    for fid in free:
        st.pairs.accept(tuple(fid), tuple(one), ssim=None, how="manual")
    st._fill_pairs()
    share = 60 / len(st.pairs)
    assert st.pairs_count.text().endswith(f"\u26a0 {share:.0%} on {one[0]}:{one[1]}"), st.pairs_count.text()
    assert "use one s23 frame" in st.pairs_count.toolTip() and "choose again" in st.pairs_count.toolTip()
    # The title says it too, where a narrow window elides the count line away.
    assert st.pairs_title.text().endswith("\u26a0") and "use one s23 frame" in st.pairs_title.toolTip()


def test_correspondences_delta_accept_undo_and_auto(demo_window, qtbot, open_step, demo_dir):
    (demo_dir / "correspondence" / "pairs.json").unlink()  # start with no pairs
    assert demo_window.open_project(demo_dir)
    st = open_step(demo_window, "correspondences")
    reloads = []  # the step's own saves and jobs are not "what another program changed"
    demo_window.watcher.files_changed.connect(lambda: reloads.append("files"))
    qtbot.waitUntil(lambda: st.cands is not None, timeout=SLOW)  # the cached matrix: quick
    assert st.pairs is not None and len(st.pairs) == 0
    n_src = len(st.ssim.source_ids)
    assert st.row_slider.maximum() == n_src - 1
    assert st.delta_label.text() == f"δ = {st.cands.delta:.3f}"
    qtbot.waitUntil(lambda: not st.bg.pending("thumbs"), timeout=SLOW)

    # Delta: a lower threshold lets more target frames in, a higher one fewer; the counts follow live.
    d0, total0, label0 = st.cands.delta, int(st.cands.counts.sum()), st.counts_label.text()
    st.delta_slider.setFocus()
    for _ in range(3):
        qtbot.keyClick(st.delta_slider, Qt.Key.Key_PageDown)
    assert st.cands.delta == pytest.approx(d0 - 0.06, abs=0.0015)
    assert int(st.cands.counts.sum()) > total0 and st.counts_label.text() != label0
    qtbot.keyClick(st.delta_slider, Qt.Key.Key_End)  # delta = 1: only identical EIs
    assert st.cands.delta == 1.0 and int(st.cands.counts.sum()) < total0
    st.delta_slider.setValue(round(d0 * 1000))  # back to the data's delta (a drag)
    assert st.cands.delta == pytest.approx(d0, abs=0.0015)

    # The current frame: its candidates, best first, with their scores and thumbnails.
    st.setFocus()
    r = st._first_open_row()
    st.goto_row(r)
    # The frame's id leads the title (eliding a long subject name must not hide it).
    from curator_gui.widgets.tools import frame_id_text

    fid = frame_id_text(st.current_source())
    assert st.source_title.text().startswith(f"Source  {fid}") and st.source_info.toolTip().startswith(fid)
    # Beside the EI: short lines (long ones wrapped to seven and the step scrolled at 1024x700).
    assert st.source_info.text().startswith(f"frame {r + 1} of ") and "not paired yet" in st.source_info.text()
    cards = [c for c in st.cards if c.isVisible()]
    assert cards and cards[0].target is not None and cards[0].image.image() is not None
    scores = [float(c.score.text()) for c in cards]
    assert scores == sorted(scores, reverse=True) and scores[-1] >= st.cands.delta

    # Enter accepts the first candidate, saves, and moves on.
    src, top = st.current_source(), cards[0].target
    qtbot.keyClick(st, Qt.Key.Key_Return)
    saved = store.load_pairs(Project.open(demo_dir))
    assert saved.get(src).target == top and saved.get(src).how == "manual"
    assert st.current_source() != src
    assert st.pair_list.count() == 1 and "→" in st.pair_list.item(0).text()

    # A click on the second candidate of the next frame accepts it.
    src2 = st.current_source()
    second = next((c for c in st.cards[1:] if c.isVisible()), None)
    if second is None:  # this frame has one candidate only: take the first
        second = st.cards[0]
    target2 = second.target
    qtbot.mouseClick(second, LEFT)
    assert store.load_pairs(Project.open(demo_dir)).get(src2).target == target2
    assert len(st.pairs) == 2

    # Edit > Undo names the accept and undoes it here too (it was greyed out outside Landmarks
    # while naming the step's last change); Edit > Redo puts it back.
    undo, redo = demo_window.actions["undo"], demo_window.actions["redo"]
    assert undo.isEnabled() and undo.text().startswith("Undo Accept ")
    undo.trigger()
    assert src2 not in store.load_pairs(Project.open(demo_dir)) and len(st.pairs) == 1
    # Said in the status bar: one history for the window, so an undo says what it undid.
    assert demo_window.statusBar().currentMessage().startswith("Undone: Accept ")
    assert redo.isEnabled()
    redo.trigger()
    assert demo_window.statusBar().currentMessage().startswith("Redone: Accept ")
    assert store.load_pairs(Project.open(demo_dir)).get(src2).target == target2 and len(st.pairs) == 2

    # S skips (nothing accepted); Ctrl+Z undoes the click (and shows that frame), Ctrl+Shift+Z redoes it.
    here = st.current_source()
    qtbot.keyClick(st, Qt.Key.Key_S)
    assert st.current_source() != here and len(st.pairs) == 2
    qtbot.keyClick(st, Qt.Key.Key_Z, Qt.KeyboardModifier.ControlModifier)
    assert src2 not in store.load_pairs(Project.open(demo_dir)) and len(st.pairs) == 1
    assert st.current_source() == src2
    qtbot.keyClick(st, Qt.Key.Key_Z, Qt.KeyboardModifier.ControlModifier | Qt.KeyboardModifier.ShiftModifier)
    assert store.load_pairs(Project.open(demo_dir)).get(src2).target == target2
    click(qtbot, st.undo_button)
    assert len(store.load_pairs(Project.open(demo_dir))) == 1

    # Choose N automatically: the user's pair is kept; one undo removes the automatic ones.
    st.n_spin.setValue(15)
    click(qtbot, st.auto_button)
    qtbot.waitUntil(lambda: not st.job.busy, timeout=SLOW)
    on_disk = store.load_pairs(Project.open(demo_dir))
    auto = [p for p in on_disk if p.how == "auto"]
    assert 1 <= len(auto) <= 15 and on_disk.get(src).target == top
    assert st.pair_list.count() == len(on_disk) and "automatic" in st.pairs_count.text()
    click(qtbot, st.undo_button)
    after = store.load_pairs(Project.open(demo_dir))
    assert len(after) == 1 and after.get(src).target == top
    # The undo history is the window's one QUndoStack (View > History lists the pair commands).
    stack = demo_window.undo_stack
    texts = [stack.text(i) for i in range(stack.count())]
    assert any(t.startswith("Accept ") for t in texts) and any(t.startswith("Choose ") for t in texts)
    click(qtbot, st.clear_button)
    assert len(store.load_pairs(Project.open(demo_dir))) == 0 and st.pair_list.count() == 0
    click(qtbot, st.undo_button)
    assert len(store.load_pairs(Project.open(demo_dir))) == 1 and st.pair_list.count() == 1
    from curator_gui import errors

    assert demo_window.current_step() is st and errors.ERRORS_SHOWN == []
    qtbot.wait(1000)  # longer than the watcher's settle time
    assert reloads == []

    # A landmark edit on top of the history: the pairs panel's Undo leaves it alone (it had
    # taken back an annotation of the Landmarks step) and says where it is undone.
    s = demo_window.session
    key = s.key
    before = s.doc.points.copy()
    s.move_points([30], [before[30] + 2.0])
    assert not st.undo_button.isEnabled() and "Edit > Undo" in st.undo_button.toolTip()
    assert f" at {key.clip}:{key.index}" in st.undo_button.toolTip()
    st.undo()  # what the button would do: nothing, and why
    assert np.allclose(s.doc.points[30], before[30] + 2.0) and "No pair change" in \
        demo_window.statusBar().currentMessage()
    demo_window.actions["undo"].trigger()  # Edit > Undo takes it back, and says so
    s.goto(key)
    assert np.allclose(s.doc.points[30], before[30])
    assert demo_window.statusBar().currentMessage().startswith("Undone: ")
    assert st.undo_button.isEnabled()  # a pair change is next again


def test_ssim_is_computed_off_the_ui_thread_and_cached(demo_window, qtbot, open_step, demo_dir, monkeypatch):
    import threading

    (demo_dir / "correspondence" / "ssim.npz").unlink()  # no cache: the real computation
    real, where, reports = correspondence.compute_ssim, [], []

    def recorded(project, progress=None, **kw):
        where.append(threading.get_ident())
        return real(project, lambda d, t: (reports.append((d, t)), progress(d, t)), **kw)

    monkeypatch.setattr(correspondence_step, "compute_ssim", recorded)
    assert demo_window.open_project(demo_dir)
    st = open_step(demo_window, "correspondences")
    assert st.job.busy and st.job.bar.isVisible() and st.job.cancel_button.isVisible()
    qtbot.waitUntil(lambda: st.cands is not None, timeout=SLOW)
    assert where and threading.get_ident() not in where and reports
    assert (demo_dir / "correspondence" / "ssim.npz").is_file() and not st.job.bar.isVisible()
    assert st.ssim.matrix.shape == (len(st.ssim.source_ids), len(st.ssim.target_ids))


def test_ssim_cancel(demo_window, qtbot, open_step, demo_dir, monkeypatch):
    """Cancel stops the computation at its next progress report; no dialog, nothing shown as done."""
    import threading

    def endless(project, progress=None, **kw):
        for k in range(100_000):
            progress(k, 100_000)
            threading.Event().wait(0.01)
        raise AssertionError("not cancelled")

    monkeypatch.setattr(correspondence_step, "compute_ssim", endless)
    assert demo_window.open_project(demo_dir)
    st = open_step(demo_window, "correspondences")
    qtbot.waitUntil(lambda: st.job.bar.maximum() > 0, timeout=SLOW)  # the first progress report
    click(qtbot, st.job.cancel_button)
    qtbot.waitUntil(lambda: not st.job.busy, timeout=SLOW)
    assert st.job.label.text() == "Cancelled" and st.ssim is None
    assert st.compute_button.isEnabled()
    from curator_gui import errors

    assert errors.ERRORS_SHOWN == []  # a cancel is not an error


# ------------------------------------------------------------------ train
def test_train_step_table_and_heatmaps(demo_window, qtbot, open_step, demo_dir):
    st = open_step(demo_window, "train")
    qtbot.waitUntil(lambda: st.method_box.count() == 3, timeout=30_000)  # the template's saved mappings
    assert not st.checks["gp"].isChecked()
    st.checks["theobald"].click()  # ridge only: the quickest to train and evaluate
    st.checks["sparse"].click()
    assert st.chosen_methods() == ["ridge"]
    click(qtbot, st.train_button)
    assert st.job.busy and not st.train_button.isEnabled()
    shown = set()  # the bar reads in percent (it read "571 / 1000", units of nothing; GUI review)
    qtbot.waitUntil(lambda: shown.add(st.job.bar.format()) or not st.job.busy, timeout=SLOW)
    assert any(f.endswith(" %") for f in shown) and not any("/ 1000" in f for f in shown), shown
    rows = {st.table.item(r, 0).text().split()[0]: r for r in range(st.table.rowCount())}
    assert {"ridge", "mean"} <= set(rows)
    for m in ("ridge", "mean"):
        shape, tex = (float(st.table.item(rows[m], c).text()) for c in (1, 2))
        assert shape > 0 and tex > 0
    # The mean predictor is the baseline the methods should beat on shape.
    assert float(st.table.item(rows["ridge"], 1).text()) < float(st.table.item(rows["mean"], 1).text())
    # A method that does worse than mean says so in its cell (it was shown as neutral text).
    for m, r in rows.items():
        for c in (1, 2):
            it, base = st.table.item(r, c), float(st.table.item(rows["mean"], c).text())
            worse = m != "mean" and it.text() != "-" and float(it.text()) > base
            assert it.toolTip().startswith("worse than mean") == worse, (m, c, it.text(), base)
    assert st.table.item(rows["sparse"], 1).text() == "-"  # trained earlier, not evaluated now
    # Heatmaps of the chosen method: W is (target params x source params).
    st.method_box.setCurrentText("ridge")
    regs = store.load_mapping(Project.open(demo_dir), "ridge")
    for part in ("upper", "lower", "texture"):
        W = regs[part].matrices()["W"]
        assert st.images[part].image.shape == W.shape
        lo, hi = st.bars[part].levels()
        assert lo == pytest.approx(-np.abs(W).max()) and hi == pytest.approx(np.abs(W).max())
        # the axes number the modes at the cells' centres, from 1
        for side, n in (("bottom", W.shape[1]), ("left", W.shape[0])):
            shown = st.plot_items[part].getAxis(side)._tickLevels[0]  # what setTicks set
            assert shown[0] == (0.5, "1") and all(str(int(v + 0.5)) == t for v, t in shown), shown
            assert 1 <= len(shown) <= min(n, 8)
    # A click in the table shows that method's matrices.
    st.table.selectRow(rows["theobald"])
    assert st.method_box.currentText() == "theobald"

    # Saved with the mappings: reopening the project shows the same table.
    def table():
        return {st.table.item(r, 0).text().split()[0]: (st.table.item(r, 1).text(), st.table.item(r, 2).text())
                for r in range(st.table.rowCount())}

    shown = table()
    assert (demo_dir / "mappings" / "leave_one_out.json").exists()
    assert demo_window.open_project(demo_dir)
    st = open_step(demo_window, "train")
    qtbot.waitUntil(lambda: "mean" in table(), timeout=30_000)
    assert table()["ridge"] == shown["ridge"] and table()["mean"] == shown["mean"]
    # Current; the methods trained but never evaluated are said to be ("-" alone read as
    # nothing; a GUI check on a project trained by aamcore train).
    qtbot.waitUntil(lambda: st.table_note.text() == "Not evaluated yet: theobald, sparse (\u201c-\u201d). "
                                                    "Evaluate only measures them.", timeout=30_000)
    # The pairs changed while the project is open (Ctrl+Z of Choose N here, a pair removed in
    # the Correspondences step): the table says at once that its numbers are out of date.
    cs = open_step(demo_window, "correspondences")
    qtbot.waitUntil(lambda: cs.cands is not None and cs.pairs is not None and len(cs.pairs) > 0, timeout=SLOW)
    cs.goto_row(next(i for i, f in enumerate(cs.ssim.source_ids) if tuple(f) in cs.pairs))
    qtbot.keyClick(cs, Qt.Key.Key_Delete)  # removes this frame's pair
    st = open_step(demo_window, "train")
    assert st.table_note.isVisible() and "to measure again" in st.table_note.text()
    from PySide6.QtWidgets import QApplication

    demo_window.activateWindow()  # a window shortcut needs the window active
    qtbot.waitUntil(lambda: QApplication.activeWindow() is demo_window, timeout=5_000)
    qtbot.keyClick(st, Qt.Key.Key_Z, Qt.KeyboardModifier.ControlModifier)  # the pair back: current again
    assert demo_window.statusBar().currentMessage().startswith("Undone: ")
    assert "to measure again" not in st.table_note.text()
    # Other pairs since: the saved numbers are shown as out of date, with what to do.
    p = Project.open(demo_dir)
    ps = store.load_pairs(p)
    ps.reject(next(iter(ps)).source)
    store.save_pairs(p, ps)
    assert demo_window.open_project(demo_dir)
    st = open_step(demo_window, "train")
    qtbot.waitUntil(lambda: "mean" in table(), timeout=30_000)
    assert st.table_note.isVisible() and "to measure again" in st.table_note.text()


def test_train_cancelled_while_evaluating_shows_what_it_saved(demo_window, qtbot, open_step, demo_dir):
    # Cancel after the mappings were trained and saved, during the leave-one-out
    # evaluation: the step had said "trained: ..., gp" while its method list and matrices
    # did not have gp. What was saved is shown.
    st = open_step(demo_window, "train")
    qtbot.waitUntil(lambda: st.method_box.count() == 3, timeout=30_000)  # the template's saved mappings
    for m in ("theobald", "ridge", "sparse", "gp"):
        st.checks[m].click()
    assert st.chosen_methods() == ["gp"]
    gp = Project.open(demo_dir).mapping_path("gp")
    assert not gp.exists()
    click(qtbot, st.train_button)
    qtbot.waitUntil(lambda: gp.exists(), timeout=SLOW)  # trained; now evaluating
    assert st.job.busy
    click(qtbot, st.job.cancel_button)
    qtbot.waitUntil(lambda: not st.job.busy, timeout=SLOW)
    assert "ancelled" in st.job.label.text()
    qtbot.waitUntil(lambda: st.method_box.findText("gp") >= 0, timeout=30_000)
    st.method_box.setCurrentText("gp")
    assert st.images["upper"].image is not None


def test_mode_ticks_number_the_cells_from_one():
    from curator_gui.steps.train_step import mode_ticks

    assert mode_ticks(2) == [(0.5, "1"), (1.5, "2")]
    assert mode_ticks(8) == [(i + 0.5, str(i + 1)) for i in range(8)]
    assert mode_ticks(14) == [(0.5, "1"), (2.5, "3"), (4.5, "5"), (6.5, "7"), (8.5, "9"), (10.5, "11"), (12.5, "13")]
    assert [t for _, t in mode_ticks(55)] == ["1", "11", "21", "31", "41", "51"]
    assert mode_ticks(1) == [(0.5, "1")]


def test_train_says_what_it_needs_before_it_can_run(demo_window, qtbot, open_step, demo_dir):
    """No pairs: Train is disabled, and its tooltip and needs line name the next action."""
    from curator_gui import errors

    (demo_dir / "correspondence" / "pairs.json").unlink()
    assert demo_window.open_project(demo_dir)
    st = open_step(demo_window, "train")
    assert not st.train_button.isEnabled()
    for text in (st.train_button.toolTip(), st.needs.text()):
        assert "0 accepted pairs" in text and "Correspondences step" in text and "aamcore" not in text
    assert st.needs.isVisible() and errors.ERRORS_SHOWN == []
    # The library's own message, if it is reached anyway, is shown in GUI terms.
    from aamcore.errors import AamError

    text = errors.error_text(AamError("/p: subject 's1' has no model yet; run 'aamcore build' first"))
    assert "aamcore" not in text and "Build models and track clips" in text


# ------------------------------------------------------------------ preview and export
def test_preview_scrub_play_switch_method_and_export(demo_window, qtbot, open_step, demo_dir, tmp_path, monkeypatch):
    from aamcore.io.video.reader import probe

    st = open_step(demo_window, "export")
    assert st.clip_box.currentData() == "bbaf2n"  # unseen clips first
    assert st.method_box.currentData() == "sparse"
    # The trained methods, and the mean predictor to compare against.
    assert [st.method_box.itemData(i) for i in range(st.method_box.count())] == ["theobald", "ridge", "sparse", "mean"]
    sel = st.selection()
    qtbot.waitUntil(lambda: len(st.cache.get(sel, {})) >= 5, timeout=SLOW)
    assert st.source_view.image() is not None and st.result_view.image() is not None
    # Scrub with the keyboard: the frame, the slider and the plot cursors follow.
    st.setFocus()
    for _ in range(3):
        qtbot.keyClick(st, Qt.Key.Key_Right)
    assert st.index == 3 and st.slider.value() == 3 and st.cursors["lip"].value() == 3
    assert st._shown == (sel, 3)
    st.slider.setValue(1)
    assert st.index == 1 and st._shown == (sel, 1)
    # Dynamics of source and result (Fig. 8b), with r in the titles.
    qtbot.waitUntil(lambda: st.curves["lip"][1].getData()[0] is not None
                    and len(st.curves["lip"][1].getData()[0]) == 75, timeout=SLOW)
    assert "r = " in st.plot_items["lip"].titleLabel.text
    # The mouth width too (where rounding shows), with its own r.
    assert len(st.curves["width"][1].getData()[0]) == 75
    assert "mouth width" in st.plot_items["width"].titleLabel.text and "r = " in st.plot_items["width"].titleLabel.text
    # Play at the clip's fps, then pause.
    assert st.timer.interval() == 40
    click(qtbot, st.play_button)
    assert st.playing and "Pause" in st.play_button.text()
    qtbot.waitUntil(lambda: st.index >= 4, timeout=SLOW)
    qtbot.keyClick(st, Qt.Key.Key_Space)
    assert not st.playing
    # Switch method: its own frames; back to sparse: from the cache, at once.
    qtbot.waitUntil(lambda: sel in st.complete, timeout=SLOW)
    st.method_box.setCurrentIndex(st.method_box.findData("ridge"))
    ridge = st.selection()
    assert ridge[2] == "ridge" and "ridge" in st.result_title.text()
    qtbot.waitUntil(lambda: len(st.cache.get(ridge, {})) > st.index, timeout=SLOW)
    st.method_box.setCurrentIndex(st.method_box.findData("sparse"))
    assert st._shown == (sel, st.index)  # no waiting: cached

    # Two methods side by side: sparse | ridge (cached already), frame for frame.
    assert not st.compare_col.isVisible()
    st.compare_box.setCurrentIndex(st.compare_box.findData("ridge"))
    assert st.compare_col.isVisible() and st.compare_selection() == ridge
    qtbot.waitUntil(lambda: st.compare_view.image() is not None, timeout=SLOW)
    assert "ridge" in st.compare_title.text()
    # ...and in the plots: ridge's result dashed beside sparse's, both r in each title.
    def compared_points():
        y = st.compare_curves["lip"].getData()[1]
        return 0 if y is None else len(y)

    qtbot.waitUntil(lambda: compared_points() == st.n_frames, timeout=SLOW)
    assert "/" in st.plot_items["lip"].titleLabel.text and "┅ ridge" in st.key_label.text()
    view = st.plots.viewport().width()
    assert all(p.sceneBoundingRect().right() <= view + 1 for p in st.plot_items.values())  # none cut off
    sparse_lip, ridge_lip = st.curves["lip"][1].getData()[1], st.compare_curves["lip"].getData()[1]
    assert not np.allclose(sparse_lip, ridge_lip)  # two methods, two results
    # The method shown is not offered to compare with itself.
    item = st.compare_box.model().item(st.compare_box.findData("sparse"))
    assert not item.isEnabled() and st.compare_box.model().item(st.compare_box.findData("ridge")).isEnabled()
    st.compare_box.setCurrentIndex(0)
    assert not st.compare_col.isVisible()
    assert compared_points() == 0 and "┅" not in st.key_label.text()
    # Sound: the source clip's (QtMultimedia), or a visible note saying what is missing.
    if st.audio.available:
        assert st.audio.path == demo_window.project.clip_path("s1", "bbaf2n")
    else:
        assert st.sound_note.isVisible() and "PySide6-Addons" in st.sound_note.text()

    # Export: side by side with landmarks, to a file the test reads back.
    opened = []
    monkeypatch.setattr("curator_gui.widgets.export_dialog.QDesktopServices.openUrl", lambda url: opened.append(url))
    click(qtbot, st.export_button)
    dlg = st.export_dialog
    assert dlg.clip_box.currentData() == "bbaf2n" and dlg.method_box.currentData() == "sparse"
    # The batch's default name (one pattern for one idea: CLIP_METHOD_on_SCENE[_side-by-side][_landmarks]).
    assert dlg.out_edit.text().endswith("bbaf2n_sparse_on_lrwp9a.mp4")
    dlg.layout_side.click()
    dlg.landmarks.click()
    assert dlg.out_edit.text().endswith("bbaf2n_sparse_on_lrwp9a_side-by-side_landmarks.mp4")
    out = tmp_path / "exports" / "side.mp4"
    dlg.out_edit.clear()
    qtbot.keyClicks(dlg.out_edit, str(out))
    click(qtbot, dlg.export_button)
    assert dlg.job.busy and not dlg.export_button.isEnabled()
    qtbot.waitUntil(lambda: not dlg.job.busy, timeout=SLOW)
    assert dlg.result is not None, dlg.job.label.text()
    info = probe(out)
    assert info.n_frames == 75 and info.fps == pytest.approx(25.0) and info.has_audio
    assert info.width == 2 * 360  # source | result
    assert out.name in dlg.done_label.text() and dlg.open_folder_button.isVisible()
    click(qtbot, dlg.open_folder_button)
    assert opened and opened[0].toLocalFile() == str(out.parent)

    # The same file again: asked first; "Keep it" leaves the file as it was.
    from curator_gui import errors

    before = out.stat().st_mtime_ns
    errors.ANSWERS[:] = [False]
    click(qtbot, dlg.export_button)
    assert errors.QUESTIONS_ASKED and out.name in errors.QUESTIONS_ASKED[-1] and "Replace" in errors.QUESTIONS_ASKED[-1]
    assert not dlg.job.busy and out.stat().st_mtime_ns == before
    assert "Not exported" in dlg.done_label.text()
    dlg.close()


def test_preview_eyes_follow_the_source_as_a_project_setting(demo_window, qtbot, open_step, demo_dir):
    from aamcore.steps.transfer import dynamics, prepare_transfer

    st = open_step(demo_window, "export")
    sel = st.selection()
    clip, onto, method = sel
    pr = Project.open(demo_dir)
    want = {e: dynamics(pr, clip, method, onto, prepare_transfer(pr, method, eye_opening=e))["result"]["eye"]
            for e in ("mapped", "geometric")}
    assert not np.allclose(want["mapped"], want["geometric"])

    def plotted(e):
        y = st.curves["eye"][1].getData()[1]
        return y is not None and len(y) == len(want[e]) and np.allclose(y, want[e])

    assert st.eyes_box.currentData() == "mapped"
    # The user picks "follow the source" from the list while the preview is still being
    # made: saved in the project, and the preview is made again with it, to its end (a
    # change during a transfer had restarted it over and over).
    qtbot.waitUntil(lambda: len(st.cache.get(sel, {})) >= 3, timeout=SLOW)
    assert sel not in st.complete and st.job.busy
    choose(qtbot, st.eyes_box, "geometric")
    assert Project.open(demo_dir).settings["eye_opening"] == "geometric"
    qtbot.waitUntil(lambda: sel in st.complete, timeout=SLOW)
    assert len(st.cache[sel]) == 75 and not st.job.busy
    qtbot.waitUntil(lambda: plotted("geometric"), timeout=SLOW)
    # The export uses it, and its dialog says so.
    click(qtbot, st.export_button)
    dialog = st.export_dialog
    assert dialog.eyes_note.text().startswith("follow the source")
    # ... except for the mean baseline, whose eyes stay mapped: choosing it says so.
    choose(qtbot, dialog.method_box, "mean")
    assert dialog.eyes_note.text().startswith("as mapped  (the mean baseline")
    dialog.close()
    # Another program changes it back while the step is on screen: the step shows it and
    # makes the preview again (before, the old frames stayed while the export used the other).
    Project.open(demo_dir).set_setting("eye_opening", "mapped")
    demo_window.watcher.check()
    qtbot.waitUntil(lambda: st.eyes_box.currentData() == "mapped", timeout=10_000)
    qtbot.waitUntil(lambda: sel in st.complete and plotted("mapped"), timeout=SLOW)
    assert len(st.cache[sel]) == 75


def test_preview_says_when_the_mapping_was_trained_on_other_pairs(demo_window, qtbot, open_step):
    """An undo of accepted pairs (or a rebuilt model) leaves the trained mapping as it was:
    the Preview says so, as the Train step does, and the note goes once the pairs are back."""
    w = demo_window
    st = open_step(w, "export")
    pairs = w.project.pairs_path()
    before = pairs.read_bytes()
    assert "trained before" not in st.missing.text()
    doc = json.loads(before)
    doc["pairs"] = doc["pairs"][:-10]  # ten pairs taken away
    pairs.write_text(json.dumps(doc))
    w.refresh_status()
    method = st.method_box.currentData()
    assert st.missing.isVisible()
    assert f"The {method} mapping was trained before the accepted pairs or a model last changed" in st.missing.text()
    assert "Train and evaluate in the Train step" in st.missing.text()  # the GUI's words, not the CLI's
    pairs.write_bytes(before)
    w.refresh_status()
    assert "trained before" not in st.missing.text()


def test_preview_warns_when_the_target_never_opens_its_mouth(demo_window, qtbot, open_step):
    """The library's coverage warning appears in the Preview's note line once the target's
    annotated frames all have closed lips, and goes when they are restored."""
    w = demo_window
    st = open_step(w, "export")
    assert "opens the mouth" not in st.missing.text()
    pr = w.project
    before = {(c, i): pr.annotation("s23", c, i) for c, i in pr.annotated_frames("s23")}
    for (c, i), pts in before.items():
        closed = pts.copy()
        closed[[67, 66, 65]] = closed[[61, 62, 63]]
        pr.set_annotation("s23", c, i, closed)
    w.refresh_status()
    assert st.missing.isVisible()
    assert "s23 opens the mouth over 0% of the range s1 does" in st.missing.text()
    assert "annotate a few of those frames and rebuild" in st.missing.text()
    # More notes than fit: two lines on screen, the rest counted, every one in the tooltip
    # (four wrapped notes pushed the plots below a 1024x700 window). The head-turn notes are
    # what ``outline_warnings`` gives when the dynamics arrive.
    st._outline = ["scene d12:40-60 turns the head away (first)", "scene d12:90-99 turns the head away (second)"]
    st._show_needs()
    shown = st.missing.text().splitlines()
    assert len(shown) == 2 and shown[0].startswith("s23 opens the mouth") and shown[1].startswith("(+2 more notes")
    assert "(first)" in st.missing.toolTip() and "(second)" in st.missing.toolTip()
    assert "opens the mouth" in st.missing.toolTip()
    st._outline = []
    for (c, i), pts in before.items():
        pr.set_annotation("s23", c, i, pts)
    w.refresh_status()
    assert "opens the mouth" not in st.missing.text()


def _export_dialog(window, qtbot, clip, out):
    """The Export dialog on ``clip`` (ridge), shown, writing to ``out``."""
    from curator_gui.widgets.export_dialog import ExportDialog

    dlg = ExportDialog(window.project, window, clip=clip, method="ridge")
    qtbot.addWidget(dlg)
    dlg.out_edit.setText(str(out))
    dlg._auto_name = False
    dlg.show()
    qtbot.waitExposed(dlg)
    return dlg


def test_export_cancel_leaves_no_file(demo_window, qtbot, open_step, demo_dir, tmp_path):
    out = tmp_path / "cancelled.mp4"
    dlg = _export_dialog(demo_window, qtbot, "bbaf2n", out)
    where = {b: b.mapTo(dlg, b.rect().topLeft()) for b in (dlg.export_button, dlg.close_button)}
    click(qtbot, dlg.export_button)
    qtbot.waitUntil(lambda: dlg.job.bar.maximum() > 0, timeout=SLOW)  # running, with progress
    # The buttons stay where they were (they moved down as the progress row appeared).
    assert {b: b.mapTo(dlg, b.rect().topLeft()) for b in where} == where
    click(qtbot, dlg.job.cancel_button)
    qtbot.waitUntil(lambda: not dlg.job.busy, timeout=SLOW)
    assert dlg.job.label.text() == "Cancelled" and dlg.result is None
    assert not out.exists()
    # the controls come back once the worker has finished (a signal after the error's)
    qtbot.waitUntil(dlg.export_button.isEnabled, timeout=SLOW)


def test_enter_or_escape_during_an_export_never_stops_it_unasked(demo_window, qtbot, demo_dir, tmp_path):
    from curator_gui import errors

    out = tmp_path / "kept.mp4"
    dlg = _export_dialog(demo_window, qtbot, "lrbr4n", out)
    click(qtbot, dlg.export_button)
    qtbot.waitUntil(lambda: dlg.job.bar.maximum() > 0, timeout=SLOW)
    # Enter: no button takes it (Export is disabled, Close is never the default).
    qtbot.keyClick(dlg, Qt.Key.Key_Return)
    assert dlg.isVisible() and dlg.job.busy and not errors.QUESTIONS_ASKED
    # Esc asks; "Keep exporting" keeps it going.
    errors.ANSWERS.append(False)
    qtbot.keyClick(dlg, Qt.Key.Key_Escape)
    assert errors.QUESTIONS_ASKED and "kept.mp4 is being exported" in errors.QUESTIONS_ASKED[-1]
    assert dlg.isVisible() and dlg.job.busy
    # Asked again, "Stop the export": stopped, nothing written, and the window says so.
    errors.ANSWERS.append(True)
    qtbot.keyClick(dlg, Qt.Key.Key_Escape)
    assert not dlg.isVisible()
    qtbot.waitUntil(lambda: not dlg.job.busy, timeout=SLOW)
    assert not out.exists()
    assert demo_window.statusBar().currentMessage() == "Export of kept.mp4 stopped"


# ------------------------------------------------------------------ build and track (fast stand-ins)
def test_build_and_track_button_runs_both_subjects_off_thread(demo_window, qtbot, open_step, monkeypatch):
    """The button's wiring: build then track each subject, one progress bar, cancel between calls.

    The real calls take minutes; stand-ins with the documented signatures record
    what the step asks for (the library's own tests cover building and tracking).
    """
    import threading

    calls, threads, gate = [], set(), threading.Event()

    def build(project, subject, progress=None):
        threads.add(threading.get_ident())
        calls.append(("build", subject))
        for k in range(3):
            progress(k + 1, 3)

    def track(project, subject, clips=None, algorithm=None, progress=None):
        calls.append(("track", subject))
        for k in range(3):
            progress(k + 1, 3)
        if subject == "s23":
            gate.wait(10)
        return {}

    from curator_gui.model import actions

    monkeypatch.setattr(actions, "build_subject", build)
    monkeypatch.setattr(actions, "track_subject", track)
    w = demo_window
    st = open_step(w, "reference")
    assert st.prepare_button.text() == "Rebuild and retrack"  # the template has models and tracks
    click(qtbot, st.prepare_button)
    qtbot.waitUntil(lambda: ("track", "s23") in calls, timeout=10_000)
    # Its own action, with progress in the status bar (not in the step).
    assert w.build_worker is not None and w.progress.isVisible() and w.cancel_button.isVisible()
    assert "Building models" in w.progress_label.text()
    assert not st.prepare_button.isEnabled() and not w.act_build.isEnabled()
    gate.set()
    qtbot.waitUntil(lambda: w.build_worker is None, timeout=10_000)
    assert [c[0] for c in calls] == ["build", "track", "build", "track"]
    assert [c[1] for c in calls] == ["s1", "s1", "s23", "s23"]
    assert threading.get_ident() not in threads  # never on the UI thread
    assert st.prepare_button.isEnabled() and "Models built" in w.statusBar().currentMessage()
    assert not w.progress.isVisible() and not w.cancel_button.isVisible()

    # Cancel from the status bar: the next progress call raises Cancelled; no dialog, the action comes back.
    def slow_build(project, subject, progress=None):
        for k in range(10_000):
            progress(k, 10_000)
            threading.Event().wait(0.01)
        raise AssertionError("not cancelled")

    monkeypatch.setattr(actions, "build_subject", slow_build)
    w.act_build.trigger()  # Project > Build models and track clips (Ctrl+B)
    qtbot.waitUntil(lambda: w.progress.maximum() > 0, timeout=10_000)
    click(qtbot, w.cancel_button)
    qtbot.waitUntil(lambda: w.build_worker is None, timeout=10_000)
    from curator_gui import errors

    assert "cancelled" in w.statusBar().currentMessage() and errors.ERRORS_SHOWN == []
    assert st.prepare_button.isEnabled() and w.act_build.isEnabled()


def test_a_silent_source_clip_is_said_to_be_silent(qtbot, demo_copy, tmp_path):
    # A webcam clip without a sound track: the Export dialog had promised "the source
    # clip's audio" and the Preview blamed a missing QtMultimedia (installing it would not
    # have helped). Both say the clip is silent now.
    import repo_data
    from aamcore.io.video.reader import VideoWriter
    from cli_tool import aamcore
    from curator_gui.widgets.audio import ClipAudio
    from curator_gui.widgets.export_dialog import ExportDialog

    silent = tmp_path / "webcam.mp4"
    with VideoWriter(silent, 25, (360, 288)) as w:
        for f in repo_data.frames("s1", "bbaf2n")[:25]:
            w.write(f)
    aamcore("add-clip", demo_copy, "--subject", "s1", silent)
    project = Project.open(demo_copy)
    dialog = ExportDialog(project)
    qtbot.addWidget(dialog)
    dialog.show()
    choose(qtbot, dialog.clip_box, "bbaf2n")
    assert dialog.format_note.text().endswith("with the source clip's audio.")
    choose(qtbot, dialog.clip_box, "webcam")
    assert dialog.format_note.text().endswith("silent: the source clip has no sound track.")
    audio = ClipAudio()
    audio.set_clip(project.clip_path("s1", "webcam"), has_audio=False)
    assert audio.note.startswith("This clip has no sound track")
    audio.set_clip(project.clip_path("s1", "bbaf2n"), has_audio=True)
    assert "no sound track" not in audio.note


def test_an_export_with_lost_frames_says_what_they_show(demo_window, qtbot, tmp_path):
    """A GUI review: an export whose source clip had 10 lost frames said only "Saved ... 78
    frames"; the frames the tracker lost were in the video as if they were good."""
    from aamcore.project.store import load_track, save_track

    project = demo_window.project
    t = load_track(project, "s1", "lrbr4n")
    t.lost[[3, 4, 5, 40]] = True
    save_track(project, "s1", "lrbr4n", t)
    out = tmp_path / "with_lost.mp4"
    dlg = _export_dialog(demo_window, qtbot, "lrbr4n", out)
    click(qtbot, dlg.export_button)
    qtbot.waitUntil(lambda: dlg.result is not None, timeout=SLOW)
    text = dlg.done_label.text()
    assert out.name in text and "4 source frames lost" in text and "last well-tracked face" in text
    assert out.exists()
    dlg.close()
