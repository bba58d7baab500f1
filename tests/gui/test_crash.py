"""Never lose work: kill the GUI process mid-session; reopening shows every finished edit."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap

import numpy as np

from aamcore.io.landmarks.pts import read_pts

SCRIPT = textwrap.dedent(
    """
    import sys, time
    import numpy as np
    from PySide6.QtCore import QPoint, Qt
    from PySide6.QtTest import QTest
    from PySide6.QtWidgets import QApplication
    from curator_gui import errors
    from curator_gui.main_window import MainWindow

    errors.suppress_dialogs(True)
    app = QApplication([])
    w = MainWindow()
    w.resize(1100, 750)
    w.show()
    w.open_project(sys.argv[1])
    s, view = w.session, w.steps[0].view
    vp = view.viewport()
    s.goto(("s1", "pripzn", 12))
    s.copy_previous()                      # edit 1: a new annotation on frame 12
    p = view.viewport_pos_of(30)
    QTest.mousePress(vp, Qt.MouseButton.LeftButton, Qt.KeyboardModifier.NoModifier, p)
    QTest.mouseMove(vp, p + QPoint(15, 0))
    QTest.mouseRelease(vp, Qt.MouseButton.LeftButton, Qt.KeyboardModifier.NoModifier, p + QPoint(15, 0))
    s.goto(("s1", "pripzn", 5))
    s.delete_annotation()                  # edit 3: frame 5's annotation removed
    s.undo()                               # ... and restored
    s.goto(("s1", "pripzn", 0))
    p = view.viewport_pos_of(8)            # a drag still in progress when the process dies
    QTest.mousePress(vp, Qt.MouseButton.LeftButton, Qt.KeyboardModifier.NoModifier, p)
    QTest.mouseMove(vp, p + QPoint(0, 30))
    app.processEvents()
    print("READY", flush=True)
    time.sleep(60)
    """
)


def test_sigkill_loses_only_the_change_in_progress(project_dir, ref, tmp_path):
    env = dict(os.environ, QT_QPA_PLATFORM="offscreen", CURATOR_GUI_SETTINGS=str(tmp_path / "s.ini"))
    before0 = read_pts(project_dir / "annotations/s1/pripzn/00000.pts")
    proc = subprocess.Popen([sys.executable, "-c", SCRIPT, str(project_dir)], stdout=subprocess.PIPE, text=True,
                            env=env)
    try:
        line = proc.stdout.readline()
        assert line.strip() == "READY", line
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)
    pripzn = ref("s1", "pripzn")
    f12 = read_pts(project_dir / "annotations/s1/pripzn/00012.pts")
    np.testing.assert_allclose(f12[0], pripzn[10][0], atol=1e-3)  # copied from frame 10
    assert f12[30][0] > pripzn[10][30][0] + 1  # and its nose tip dragged right
    np.testing.assert_allclose(read_pts(project_dir / "annotations/s1/pripzn/00005.pts"), pripzn[5], atol=1e-3)
    np.testing.assert_allclose(read_pts(project_dir / "annotations/s1/pripzn/00000.pts"), before0)  # drag lost
    assert not list((project_dir / "annotations").rglob("*.tmp"))  # no half-written file
