"""Issue 14: a missing video gives one message, is marked in the tree, and "Locate file..." relinks it."""

from __future__ import annotations

import os

import repo_data
from curator_gui import errors


def test_missing_video_one_message_marked_and_relinked(qtbot, project_dir, monkeypatch):
    from PySide6.QtWidgets import QFileDialog

    from curator_gui.main_window import MainWindow

    link = project_dir / "clips" / "s1" / "pripzn.mpg"
    assert link.is_symlink()
    os.unlink(link)  # the video was moved away
    w = MainWindow()
    qtbot.addWidget(w)
    w.resize(1280, 820)
    w.show()
    assert w.open_project(project_dir)
    assert len(errors.ERRORS_SHOWN) == 1
    msg = errors.ERRORS_SHOWN[0]
    assert "s1/pripzn" in msg and "Locate file..." in msg and "Traceback" not in msg
    item = w.tree._items[("s1", "pripzn")]
    assert item.text(1) == "missing" and "Locate file" in item.toolTip(1)
    assert "video missing: pripzn" in w.status_panel.text()
    # Browsing the missing clip (the editor, other steps) adds no dialog, only status lines.
    for i in (0, 1, 2, 5):
        w.session.goto(("s1", "pripzn", i))
    w.show_step(1)
    qtbot.wait(300)
    w.show_step(0)
    assert len(errors.ERRORS_SHOWN) == 1, errors.ERRORS_SHOWN
    assert "missing" in w.statusBar().currentMessage()
    assert not w.strip.strip_model.has_thumbnails("s1", "pripzn")

    # Right-click > Locate file...: the same video, found elsewhere.
    menu = w.tree.locate_menu("s1", "pripzn")
    act = menu.actions()[0]
    assert act.text() == "Locate file..."
    monkeypatch.setattr(QFileDialog, "getOpenFileName",
                        lambda *a, **k: (str(repo_data.clip_path("s1", "pripzn")), ""))
    act.trigger()
    assert link.exists() and ("s1", "pripzn") not in w.missing_clips
    assert item.text(1) == "3 / 75"
    w.session.goto(("s1", "pripzn", 0))
    qtbot.waitUntil(lambda: w.strip.strip_model.has_thumbnails("s1", "pripzn"), timeout=20_000)
    assert w.steps[0].view._pixmap.pixmap().width() == 360
    assert len(errors.ERRORS_SHOWN) == 1
    assert "found at" in w.statusBar().currentMessage()
    w.close()


def test_a_clip_whose_video_changed_is_reported_once_and_located_again(qtbot, project_dir, monkeypatch):
    """A GUI review: a clip replaced by a file that is no video (here: its track's clip)
    opened with an "unexpected error" dialog (StaleClipError, advice for the command line),
    then the application quit."""
    from PySide6.QtWidgets import QFileDialog

    from curator_gui.main_window import MainWindow

    link = project_dir / "clips" / "s1" / "swwv9a.mpg"  # the clip with a track
    os.unlink(link)
    link.write_text("not a video\n")
    w = MainWindow()
    qtbot.addWidget(w)
    w.resize(1280, 820)
    w.show()
    assert w.open_project(project_dir)
    assert len(errors.ERRORS_SHOWN) == 1, errors.ERRORS_SHOWN
    msg = errors.ERRORS_SHOWN[0]
    assert "s1/swwv9a" in msg and "changed since its clip was added" in msg and "Locate file..." in msg
    assert "aamcore invalidate" not in msg and "Traceback" not in msg
    item = w.tree._items[("s1", "swwv9a")]
    assert item.text(1) == "changed" and "Locate file" in item.toolTip(1)
    assert "video changed: swwv9a" in w.status_panel.text()
    for i in (0, 20, 40):  # its frames: no dialog, no traceback, its old track not shown
        w.session.goto(("s1", "swwv9a", i))
    qtbot.wait(300)
    assert len(errors.ERRORS_SHOWN) == 1, errors.ERRORS_SHOWN
    assert w.session.store.track("s1", "swwv9a") is None
    assert "changed since the clip was added" in w.statusBar().currentMessage()
    # Locate file... on the original video: the same checksum, so the track is back.
    monkeypatch.setattr(QFileDialog, "getOpenFileName",
                        lambda *a, **k: (str(repo_data.clip_path("s1", "swwv9a")), ""))
    w.tree.locate_menu("s1", "swwv9a").actions()[0].trigger()
    assert ("s1", "swwv9a") not in w.missing_clips and not w.changed_clips
    assert w.session.store.track("s1", "swwv9a") is not None
    # The frame on screen (swwv9a:40) is shown again from the video found, with no click
    # (it stayed black; a GUI check), and the strip gets its thumbnails and fit scores.
    assert w.session.key == ("s1", "swwv9a", 40)
    assert w.steps[0].view._pixmap.pixmap().width() == 360
    qtbot.waitUntil(lambda: w.strip.strip_model.has_thumbnails("s1", "swwv9a"), timeout=20_000)
    assert w.strip.strip_model.states[10] == "tracked"
    assert item.text(1) != "changed"
    assert len(errors.ERRORS_SHOWN) == 1
    w.close()
