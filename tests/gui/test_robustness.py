"""Issue 14: no traceback, no stale state, quitting during long work asks and exits cleanly.

Every test here also runs under the conftest's ``fail_on_uncaught_exceptions`` hook:
a slot that raises (even after the window closed) fails the test.
"""

from __future__ import annotations

import sys

from PySide6.QtCore import Qt

from curator_gui import errors

LEFT = Qt.MouseButton.LeftButton
SLOW = 120_000


def ctrl_q(qtbot, window):
    """Ctrl+Q as typed: the shortcut needs the window to be the active one."""
    from PySide6.QtWidgets import QApplication

    window.activateWindow()
    qtbot.waitUntil(lambda: QApplication.activeWindow() is window, timeout=5_000)
    qtbot.keyClick(window, Qt.Key.Key_Q, Qt.KeyboardModifier.ControlModifier)


def click(qtbot, widget):
    assert widget.isEnabled(), f"{widget.text() if hasattr(widget, 'text') else widget} is disabled"
    qtbot.mouseClick(widget, LEFT)


# ------------------------------------------------------------------ quitting during long work
def test_ctrl_q_during_training_asks_cancels_and_exits(demo_window, qtbot, open_step):
    st = open_step(demo_window, "train")
    qtbot.waitUntil(lambda: st.train_button.isEnabled(), timeout=30_000)
    click(qtbot, st.train_button)
    assert st.job.busy
    # "Keep working": the window stays, training goes on.
    errors.ANSWERS[:] = [False]
    ctrl_q(qtbot, demo_window)
    assert errors.QUESTIONS_ASKED and "Training" in errors.QUESTIONS_ASKED[-1]
    assert demo_window.isVisible() and demo_window.project is not None and st.job.busy
    # "Stop and quit": cancelled, closed, no exception from the late "finished" signals.
    errors.ANSWERS[:] = [True]
    ctrl_q(qtbot, demo_window)
    assert len(errors.QUESTIONS_ASKED) == 2
    assert not demo_window.isVisible() and demo_window.project is None
    assert not st.job.busy
    assert demo_window.pool.activeThreadCount() == 0


def test_quit_with_nothing_running_does_not_ask(demo_window, qtbot):
    ctrl_q(qtbot, demo_window)
    assert not demo_window.isVisible() and not errors.QUESTIONS_ASKED


# ------------------------------------------------------------------ the welcome page
def test_double_click_on_a_recent_project_opens_it(qtbot, project_dir):
    from curator_gui.main_window import MainWindow

    w = MainWindow()
    qtbot.addWidget(w)
    w.show()
    assert w.open_project(project_dir)
    w.act_close.trigger()
    lst = w.welcome.recent
    assert lst.isVisible() and lst.count() == 1
    rect = lst.visualItemRect(lst.item(0))
    qtbot.mouseClick(lst.viewport(), LEFT, pos=rect.center())
    qtbot.mouseDClick(lst.viewport(), LEFT, pos=rect.center())
    qtbot.waitUntil(lambda: w.project is not None, timeout=10_000)
    assert w.project.root == project_dir.resolve() or w.project.root == project_dir
    qtbot.wait(50)  # the queued open and the list's refill: no deleted item is touched
    w.close()


# ------------------------------------------------------------------ the exception hook
def test_the_exception_hook_logs_the_traceback_and_shows_a_dialog(qtbot, tmp_path, monkeypatch):
    from curator_gui.crash import ExceptionHook

    log = tmp_path / "logs" / "crash.log"
    monkeypatch.setenv("CURATOR_GUI_LOG", str(log))
    saved = sys.excepthook
    hook = ExceptionHook().install()
    try:
        try:
            raise ValueError("a bug in a slot")
        except ValueError:
            sys.excepthook(*sys.exc_info())
    finally:
        hook.uninstall()
    assert sys.excepthook is saved
    text = log.read_text()
    assert "Traceback" in text and "ValueError: a bug in a slot" in text
    assert errors.ERRORS_SHOWN and str(log) in errors.ERRORS_SHOWN[-1]
    assert "saved work is safe" in errors.ERRORS_SHOWN[-1]


def test_the_test_hook_sees_exceptions_raised_in_slots(qtbot, fail_on_uncaught_exceptions):
    from PySide6.QtCore import QTimer

    def broken():
        raise RuntimeError("raised inside the event loop")

    QTimer.singleShot(0, broken)
    qtbot.wait(20)
    assert any("raised inside the event loop" in t for t in fail_on_uncaught_exceptions)
    fail_on_uncaught_exceptions.clear()  # seen, so this test passes


def test_enter_in_a_question_keeps_what_is_there(qtbot, monkeypatch):
    """The export's "already exists" question had Replace as its default button: a reflexive
    Enter overwrote the earlier export. Enter now answers the safe way; a click on Replace replaces."""
    from PySide6.QtCore import QTimer
    from PySide6.QtWidgets import QApplication, QMessageBox

    monkeypatch.setattr(errors, "_SUPPRESS_DIALOGS", False)
    seen = {}

    def answer(key=None):
        box = QApplication.activeModalWidget()
        if not isinstance(box, QMessageBox):
            QTimer.singleShot(20, lambda: answer(key))
            return
        seen.setdefault("default", box.defaultButton().text())
        if key is None:
            qtbot.keyClick(box, Qt.Key.Key_Return)
        else:
            click(qtbot, next(b for b in box.buttons() if b.text() == key))

    question = "clip.mp4 already exists in exports.\n\nReplace it with this export?"
    QTimer.singleShot(20, answer)
    assert errors.ask(None, question, yes="Replace", no="Keep it") is False
    assert seen["default"] == "Keep it"
    QTimer.singleShot(20, lambda: answer("Replace"))
    assert errors.ask(None, question, yes="Replace", no="Keep it") is True


def test_ctrl_q_during_the_background_rebuild_asks(new_window, qtbot, tmp_path):
    """A GUI review: quitting while the annotation loop rebuilt the model (a child
    process) did not ask, where quitting during a build does."""
    from PySide6.QtWidgets import QMessageBox

    import repo_data

    w = new_window
    doc = repo_data.write_track_json("s1", "pripzn", tmp_path / "dlib.json")
    w.session.import_landmarks("a", "pripzn", doc, frames="0,15,30,45,60,74")
    # The frame shown (a/pripzn:0) was being suggested for when the import annotated it:
    # the import's points stay, and no question pops up about replacing them.
    qtbot.waitUntil(lambda: not w.session.busy_suggesting, timeout=20_000)
    assert w.findChild(QMessageBox, "confirmReplace") is None
    loop = w.steps[0].loop
    qtbot.waitUntil(lambda: loop.running, timeout=20_000)
    errors.ANSWERS[:] = [False]
    ctrl_q(qtbot, w)
    assert errors.QUESTIONS_ASKED and "Rebuilding a's model" in errors.QUESTIONS_ASKED[-1]
    assert w.isVisible() and loop.running
    errors.ANSWERS[:] = [True]
    ctrl_q(qtbot, w)
    assert not w.isVisible() and not loop.running


def test_a_question_about_work_closes_by_itself_when_the_work_ends(qtbot):
    """A GUI review: "... is being exported (32/78). Stop the export?" stayed up after the
    export had been saved, and then said the file was not written."""
    import time

    from PySide6.QtCore import QTimer
    from PySide6.QtWidgets import QApplication

    running = [True]
    QTimer.singleShot(300, lambda: running.__setitem__(0, False))  # the work ends
    # A guard, should the question never close: the test fails instead of hanging.
    guard = QTimer()
    guard.setSingleShot(True)
    guard.timeout.connect(lambda: QApplication.activeModalWidget() and QApplication.activeModalWidget().reject())
    guard.start(5000)
    errors.suppress_dialogs(False)
    try:
        t0 = time.monotonic()
        answer = errors.ask(None, "Stop the work?", yes="Stop", no="Keep working", still=lambda: running[0])
        took = time.monotonic() - t0
    finally:
        errors.suppress_dialogs(True)
        guard.stop()
    assert answer is None and 0.25 < took < 2.0, (answer, took)
