"""Issue 14: every step is usable at 1024x700 and 1280x820: no sideways scrolling, every action button on screen."""

from __future__ import annotations

import pytest
from PySide6.QtCore import QPoint, QRect
from PySide6.QtWidgets import QAbstractButton, QComboBox, QLabel, QSlider, QSpinBox

SLOW = 120_000


def _off_screen(window, step) -> list:
    """The visible controls of ``step`` that are not wholly inside the window, or are clipped."""
    bad = []
    win = QRect(QPoint(0, 0), window.size())
    for w in step.findChildren(QAbstractButton) + step.findChildren(QComboBox) + step.findChildren(QSpinBox) \
            + step.findChildren(QSlider):
        if not w.isVisibleTo(window) or w.window() is not window:
            continue
        top_left = w.mapTo(window, QPoint(0, 0))
        rect = QRect(top_left, w.size())
        visible = w.visibleRegion().boundingRect()
        if not win.contains(rect) or visible.width() < w.width() - 1 or visible.height() < w.height() - 1:
            name = w.text() if hasattr(w, "text") and callable(w.text) else type(w).__name__
            bad.append(f"{name!r} at {rect.getRect()} (visible {visible.getRect()})")
    return bad


# (1000, 650): the window maximised on a 1024x700 screen, less a window manager's frame and
# title bar (openbox under Xvfb gave 1008x652): at exactly 1024 the Train step (728 px) and
# the loaded Reference step (998 px: its frame caption on one line) had fitted or not by a few
# pixels, and scrolled sideways in the real window. There a step may scroll down (650 px
# tall) but never sideways, and no control may be cut.
@pytest.mark.parametrize("size", [(1000, 650), (1024, 700), (1280, 820)])
def test_every_step_fits_the_window(demo_window, qtbot, open_step, size):
    may_scroll_down = size[1] < 700
    w = demo_window
    w.resize(*size)
    qtbot.waitUntil(lambda: (w.width(), w.height()) == size, timeout=5_000)
    ps = open_step(w, "export")  # with its frames and plots (the tallest step)
    qtbot.waitUntil(lambda: len(ps.cache.get(ps.selection(), {})) >= 1, timeout=SLOW)
    cs = open_step(w, "correspondences")
    qtbot.waitUntil(lambda: cs.cands is not None, timeout=SLOW)
    # The Reference step with its frames and captions loaded (they set its width).
    rs = open_step(w, "reference")
    qtbot.waitUntil(lambda: all("suggested" in p.frame_label.text() or "reference" in p.frame_label.text()
                                for p in rs.panels), timeout=SLOW)
    problems = {}
    for i, step in enumerate(w.steps):
        w.show_step(i)
        qtbot.wait(60)
        area = w.steps._areas[i]
        sideways = area.horizontalScrollBar().isVisible()
        down = area.verticalScrollBar().isVisible() and not may_scroll_down
        off = _off_screen(w, step)
        if sideways or down or off:
            problems[step.key] = {"horizontal scroll": sideways, "vertical scroll": down, "cut": off,
                                  "min size": step.minimumSizeHint().toTuple(),
                                  "area": area.viewport().size().toTuple()}
    assert not problems, problems
    # The four dynamics plots, titles with their r, all inside the plot view.
    w.show_step([s.key for s in w.steps].index("export"))
    qtbot.waitUntil(lambda: "r = " in ps.plot_items["width"].titleLabel.text, timeout=SLOW)
    qtbot.wait(60)
    view = ps.plots.viewport().width()
    right = {k: p.sceneBoundingRect().right() for k, p in ps.plot_items.items()}
    assert all(r <= view + 1 for r in right.values()), (view, right)
    # The counts line beside the threshold wraps rather than being cut off.
    w.show_step([s.key for s in w.steps].index("correspondences"))
    qtbot.wait(60)
    label = cs.counts_label
    assert "frames have none" in label.text()
    if label.wordWrap():
        fits = label.heightForWidth(label.width()) <= label.height()
    else:
        fits = label.fontMetrics().horizontalAdvance(label.text()) <= label.contentsRect().width()
    assert fits, (label.text(), label.size().toTuple())


def test_the_preview_with_two_notes_fits_a_maximised_small_window(demo_window, qtbot, open_step):
    """The d19 -> s18 review, maximised on a 1024x700 screen: two notes (lost frames, a
    mouth that never opens) wrapped to five lines, and the sound note and the plots' key took
    a line more each, so the plots were cut under their titles behind a dark scroll bar."""
    w = demo_window
    w.resize(1000, 650)
    qtbot.waitUntil(lambda: (w.width(), w.height()) == (1000, 650), timeout=5_000)
    ps = open_step(w, "export")
    qtbot.waitUntil(lambda: len(ps.cache.get(ps.selection(), {})) >= 1, timeout=SLOW)
    # The dynamics set the step's own outline notes when they arrive: after them, ours.
    qtbot.waitUntil(lambda: "r = " in ps.plot_items["width"].titleLabel.text and not ps.bg.pending("dynamics"),
                    timeout=SLOW)
    long = ("d19man/d19: 15 of 250 frames lost by the tracker (red in the frame strip): annotate a few of "
            "them in the Landmarks step, then Build models and track clips again")
    ps._outline = [long, "s18woman opens the mouth over 4% of the range d19man does (lip 0.002-0.010 against "
                         "0.003-0.173): its model shows only what its annotated frames show, so the result's "
                         "mouth will barely open. Add s18woman footage where the mouth opens (speech)"]
    ps.sound_note.setText("No sound: QtMultimedia is not installed (it comes with PySide6-Addons: "
                          "pip install PySide6-Addons)")
    ps.sound_note.show()
    ps._show_needs()
    qtbot.wait(80)
    assert len(ps.missing.text().splitlines()) == 2 and long in ps.missing.toolTip()
    assert ps.missing.height() <= 2 * ps.missing.fontMetrics().lineSpacing() + 6  # two lines, not five
    area = w.steps._areas[[s.key for s in w.steps].index("export")]
    assert not area.verticalScrollBar().isVisible(), (ps.minimumSizeHint().toTuple(), area.viewport().size().toTuple())
    assert not _off_screen(w, ps)
    assert ps.plots.height() >= 140


def test_the_landmarks_step_asks_for_little_height(window):
    """The step's scroll area gives it its preferred height: with the suggested-frames
    list's default hint (192 px) that was 412 px, and under Xvfb at 1280x800 the review saw
    "Next frame to check" pushed below the fold by the list."""
    step = window.steps[0]
    assert step.sizeHint().height() <= 320, step.sizeHint().toTuple()
    assert step.suggested_list.sizeHint().height() <= 100


def test_long_subject_names_do_not_widen_a_step(demo_window, qtbot, open_step):
    # A studio names its subjects at length; the step titles that name them (the
    # Correspondences' source and candidates, the Preview's columns) had taken their
    # whole width, so a wild pair's step scrolled sideways at 1024x700 and cut its
    # fifth candidate and "Choose N automatically". They are elided now.
    w = demo_window
    w.resize(1000, 650)
    qtbot.waitUntil(lambda: (w.width(), w.height()) == (1000, 650), timeout=5_000)
    long = "interviewee-number-two-left-camera"
    cs = open_step(w, "correspondences")
    qtbot.waitUntil(lambda: cs.cands is not None, timeout=SLOW)
    ps = open_step(w, "export")
    qtbot.waitUntil(lambda: len(ps.cache.get(ps.selection(), {})) >= 1, timeout=SLOW)
    for step, titles in ((cs, {"source_title": f"Source  {long}  {long}:12",
                               "cand_title": f"Target candidates  ({long}, top 5 of 250, SSIM ≥ 0.906)"}),
                         (ps, {"source_title": f"Source  {long}  clip_{long}",
                               "result_title": f"Result  {long}  onto clip_{long}  (sparse)"})):
        w.show_step(list(w.steps).index(step))
        qtbot.wait(60)
        before = step.minimumSizeHint().width()
        # Checked at once, with no event processed between: the step retitles itself when
        # its own work ends, which may come at any time.
        for name, text in titles.items():
            label = getattr(step, name)
            label.setText(text)
            assert label.toolTip() == text and label.shown_text().endswith("…"), (name, label.shown_text())
        assert step.minimumSizeHint().width() == before, step.key


def test_a_new_project_fits_a_maximised_small_window(qtbot, new_window, open_step):
    """Every step of a project with nothing done yet, its Needs lines showing, fits the window
    maximised on a 1024x700 screen (1000x650 inside the window manager's frame) without
    scrolling either way: the Reference step and Train step scrolled by 2 and 43 px."""
    w = new_window
    problems = {}
    for i, step in enumerate(w.steps):
        open_step(w, step.key)
        qtbot.wait(80)
        area = w.steps._areas[i]
        needs = [lab.text() for lab in step.findChildren(QLabel) if lab.isVisible() and lab.text().startswith("Needs")]
        if i > 0:
            assert needs, f"{step.key} shows no Needs line on a new project"
        bars = area.horizontalScrollBar().isVisible(), area.verticalScrollBar().isVisible()
        if any(bars) or _off_screen(w, step):
            problems[step.key] = {"scroll": bars, "cut": _off_screen(w, step),
                                  "min size": step.minimumSizeHint().toTuple()}
    assert not problems, problems


def test_the_status_panel_shows_everything_at_1024x700(demo_window, qtbot):
    """A GUI review: the Status panel was a 4-5 line scroll box at 1024x700; the target's
    lines, the pairs and the mappings were below its fold. What is done now shares a line."""
    w = demo_window
    w.resize(1000, 650)
    qtbot.waitUntil(lambda: (w.width(), w.height()) == (1000, 650), timeout=5_000)
    qtbot.wait(50)
    bar = w.status_area.verticalScrollBar()
    assert bar.maximum() == 0, (bar.maximum(), w.status_area.height(), w.tree.height())
    text = w.status_panel.text()
    assert "s23" in text and "accepted pairs" in text and "mappings:" in text


def test_a_square_frame_does_not_make_the_landmarks_step_scroll(demo_window, qtbot):
    """A GUI check at 1024x700: with a 480x480 clip (wild d18) the Landmarks step scrolled
    and "Next frame to check" went below the fold: the view asked for its scene's size."""
    from PySide6.QtGui import QPixmap

    w = demo_window
    w.resize(1000, 650)
    qtbot.waitUntil(lambda: (w.width(), w.height()) == (1000, 650), timeout=5_000)
    step = w.steps[0]
    view = step.view
    view._pixmap.setPixmap(QPixmap(480, 480))
    view.scene().setSceneRect(-0.5, -0.5, 480, 480)
    view.updateGeometry()
    qtbot.wait(100)
    assert view.sizeHint().height() <= 240
    assert _off_screen(w, step) == []
    assert step.check_button.visibleRegion().boundingRect().height() >= step.check_button.height() - 1
