"""File > Import landmarks...: another tool's landmark file into the project, through the
window (the form, a refusal that keeps the form, undo and redo of the import, reference)."""

from __future__ import annotations

import json

import numpy as np
from PySide6.QtCore import Qt

import repo_data
from aamcore.project.project import Project
from curator_gui import errors
from curator_gui.model.store import FrameKey


def _choose_clip(dialog, subject, clip):
    i = [dialog.clip.itemData(k) for k in range(dialog.clip.count())].index((subject, clip))
    dialog.clip.setCurrentIndex(i)


def test_import_landmarks_from_the_file_menu_undo_and_reference(new_window, qtbot, tmp_path):
    w = new_window
    root = w.project.root
    assert w.act_import.isEnabled() and w.act_import in w.menuBar().actions()[0].menu().actions()
    pts = repo_data.reference("s1", "pripzn")
    doc = repo_data.write_track_json("s1", "pripzn", tmp_path / "dlib.json")

    # A file with a mirrored frame: refused, the form stays open and says why.
    data = json.loads(doc.read_text())
    data["points"][50] = np.c_[359 - pts[50][:, 0], pts[50][:, 1]].tolist()
    bad = tmp_path / "mirrored.json"
    bad.write_text(json.dumps(data))
    dialog = w.import_landmarks(bad)
    assert dialog.isVisible() and "landmark-track JSON" in dialog.findChildren(type(dialog.message))[0].text()
    _choose_clip(dialog, "a", "pripzn")
    dialog.frames.setText("every:25")
    qtbot.mouseClick(dialog.import_button, Qt.MouseButton.LeftButton)
    assert dialog.isVisible() and dialog.message.isVisible()
    assert f"{bad}: frame 50: left and right look mirrored" in dialog.message.text()
    assert Project.open(root).annotated_indices("a", "pripzn") == []
    dialog.reject()

    # The good file: three annotations, one undo step named after the file.
    dialog = w.import_landmarks(doc)
    assert dialog.frames.text() == "every:10"  # a track JSON's default
    _choose_clip(dialog, "a", "pripzn")
    dialog.frames.setText("every:25")
    qtbot.mouseClick(dialog.import_button, Qt.MouseButton.LeftButton)
    assert not dialog.isVisible()
    assert Project.open(root).annotated_indices("a", "pripzn") == [0, 25, 50]
    np.testing.assert_allclose(Project.open(root).annotation("a", "pripzn", 25), pts[25], atol=1e-3)
    assert "Imported 3 frames of annotations into a/pripzn" in w.statusBar().currentMessage()
    assert w.session.store.state(FrameKey("a", "pripzn", 25)) == "annotated"
    assert w.actions["undo"].text() == "Undo Import 3 annotations from dlib.json into pripzn"
    w.actions["undo"].trigger()
    assert Project.open(root).annotated_indices("a", "pripzn") == []
    assert w.session.store.state(FrameKey("a", "pripzn", 25)) != "annotated"
    assert "Undone: Import 3 annotations" in w.statusBar().currentMessage()
    w.actions["redo"].trigger()
    assert Project.open(root).annotated_indices("a", "pripzn") == [0, 25, 50]
    loop = w.steps[0].loop_label.text()
    assert loop.startswith("3 annotated frames of a"), loop

    # Frames annotated already (perhaps corrected by hand) are replaced only when the user says so.
    mine = Project.open(root).annotation("a", "pripzn", 25) + 1.5
    w.session.store.set(FrameKey("a", "pripzn", 25), mine)
    dialog = w.import_landmarks(doc)
    assert dialog.import_button.isDefault()
    _choose_clip(dialog, "a", "pripzn")
    dialog.frames.setText("10,25")
    errors.ANSWERS.append(False)  # Keep mine
    qtbot.mouseClick(dialog.import_button, Qt.MouseButton.LeftButton)
    assert "1 of the 2 frames is annotated already (pripzn: 25)" in errors.QUESTIONS_ASKED[-1]
    assert not dialog.isVisible()
    np.testing.assert_allclose(Project.open(root).annotation("a", "pripzn", 25), mine, atol=1e-3)
    assert Project.open(root).annotated_indices("a", "pripzn") == [0, 10, 25, 50]
    assert w.steps[0].loop_label.text().startswith("4 annotated frames of a")

    # As reference: every frame, evaluation only, not in the history.
    count = w.undo_stack.count()
    dialog = w.import_landmarks(doc)
    _choose_clip(dialog, "a", "pripzn")
    dialog.frames.setText("all")
    dialog.as_reference.setChecked(True)
    qtbot.mouseClick(dialog.import_button, Qt.MouseButton.LeftButton)
    assert not dialog.isVisible() and w.undo_stack.count() == count
    ref = Project.open(root).reference_landmarks("a", "pripzn")
    assert np.isfinite(ref).all(axis=(1, 2)).sum() == np.isfinite(pts).all(axis=(1, 2)).sum()
    assert Project.open(root).annotated_indices("a", "pripzn") == [0, 10, 25, 50]


def test_annotations_another_program_imports_feed_the_model_in_the_loop(new_window, qtbot, tmp_path):
    """``aamcore import-landmarks`` while the window is open: the panel counts the new
    frames, and with enough of them the model is rebuilt in the background."""
    from aamcore.steps.landmarks import import_landmarks

    w = new_window
    step = w.steps[0]
    qtbot.mouseClick(step.suggest_button, Qt.MouseButton.LeftButton)
    qtbot.waitUntil(lambda: step.suggested_list.count() == 8, timeout=120000)
    first = FrameKey(*step.suggested_list.item(0).data(Qt.ItemDataRole.UserRole))
    assert step.suggested_list.item(0).text().startswith("\u2022")
    doc = repo_data.write_track_json("s1", "pripzn", tmp_path / "dlib.json")
    frames = sorted({first.index, 5, 20, 35, 50, 65})
    import_landmarks(Project.open(w.project.root), "a", "pripzn", doc, frames=",".join(map(str, frames)))
    # The watcher sees it (after its settle time) and the window reloads.
    qtbot.waitUntil(lambda: "another program" in w.statusBar().currentMessage(), timeout=20000)
    assert step.suggested_list.item(0).text().startswith("\u2713")  # ticked: annotated now
    qtbot.waitUntil(lambda: step.loop.runs == 1, timeout=120000)  # 6 frames: a model is built
    assert f"rebuilt from {len(frames)} frames" in step.loop_label.text()
    assert w.project.model_path("a").exists()


def test_a_file_that_is_no_landmark_file_is_said_at_once(new_window, tmp_path):
    from curator_gui import errors

    junk = tmp_path / "notes.json"
    junk.write_text('{"hello": 1}')
    assert new_window.import_landmarks(junk) is None
    assert errors.ERRORS_SHOWN and str(junk) in errors.ERRORS_SHOWN[-1]


def test_undoing_an_import_puts_back_what_another_program_annotated(new_window, qtbot, tmp_path):
    """The undo's "before" is read from disk: frame 30, annotated by another program just
    before (the window has not reloaded yet), comes back on undo instead of being deleted."""

    w = new_window
    root = w.project.root
    doc = repo_data.write_track_json("s1", "pripzn", tmp_path / "dlib.json")
    theirs = repo_data.reference("s1", "pripzn")[30] + 2.0
    Project.open(root).set_annotation("a", "pripzn", 30, theirs)  # another program, a moment ago
    dialog = w.import_landmarks(doc)
    _choose_clip(dialog, "a", "pripzn")
    dialog.frames.setText("20,30")
    errors.ANSWERS.append(True)  # Replace them
    qtbot.mouseClick(dialog.import_button, Qt.MouseButton.LeftButton)
    assert "1 of the 2 frames is annotated already (pripzn: 30)" in errors.QUESTIONS_ASKED[-1]
    assert Project.open(root).annotated_indices("a", "pripzn") == [20, 30]
    w.actions["undo"].trigger()
    assert Project.open(root).annotated_indices("a", "pripzn") == [30]
    np.testing.assert_allclose(Project.open(root).annotation("a", "pripzn", 30), theirs, atol=1e-3)


def test_a_file_of_entries_needs_its_frames_named(new_window, qtbot):
    """A dlib XML or CSV holds entries in order: the form asks which frames they are for
    (an empty Frames had meant every frame of the clip, asked about, then refused)."""
    w = new_window
    dialog = w.import_landmarks(repo_data.fixture("dlib", "testing_with_face_landmarks.xml"))
    assert dialog.format == "dlib_xml" and dialog.frames.text() == ""
    qtbot.mouseClick(dialog.import_button, Qt.MouseButton.LeftButton)
    assert dialog.isVisible() and "Say which frames of pripzn the file's entries are for" in dialog.message.text()
    assert not errors.QUESTIONS_ASKED
    dialog.frames.setText("1,2")  # the file holds more entries than that: the library's words, the GUI's terms
    qtbot.mouseClick(dialog.import_button, Qt.MouseButton.LeftButton)
    assert "but Frames names 2" in dialog.message.text() and "--frames" not in dialog.message.text()


def test_an_exported_table_goes_onto_the_clip_and_frames_its_rows_name(new_window, qtbot, tmp_path):
    """A CSV as ``export-landmarks`` writes it: the form picks the clip it names and needs no
    frames; the annotation rows land on their own frame numbers, the fitted row is left out."""
    from aamcore.io.landmarks.csv import write_csv
    from aamcore.io.landmarks.validation import LandmarkEntry

    w = new_window
    pts = repo_data.reference("s1", "pripzn")
    table = write_csv(tmp_path / "export.csv", [
        LandmarkEntry(pts[3], clip="pripzn", frame=3), LandmarkEntry(pts[30], clip="pripzn", frame=30),
        LandmarkEntry(pts[60], clip="pripzn", frame=60, kind="tracked"),
        LandmarkEntry(pts[5], clip="elsewhere", frame=5)])
    dialog = w.import_landmarks(table)
    assert dialog.clip.currentData() == ("a", "pripzn") and dialog.frames.text() == ""
    assert "frames of clips 'elsewhere', 'pripzn'" in dialog.findChildren(type(dialog.message))[0].text()
    assert "the frames the file names" in dialog.frames.placeholderText()
    qtbot.mouseClick(dialog.import_button, Qt.MouseButton.LeftButton)
    assert not dialog.isVisible()
    assert Project.open(w.project.root).annotated_indices("a", "pripzn") == [3, 30]
    np.testing.assert_allclose(Project.open(w.project.root).annotation("a", "pripzn", 30), pts[30], atol=1e-3)
    w.actions["undo"].trigger()
    assert Project.open(w.project.root).annotated_indices("a", "pripzn") == []


def test_a_refusal_fits_the_form_and_clears_when_the_form_changes(new_window, qtbot, tmp_path):
    """A GUI review (1280x800): the form's rows were squashed under a refusal, and the
    refusal stayed after the clip it was about had been changed."""
    w = new_window
    doc = repo_data.write_track_json("s1", "pripzn", tmp_path / "dlib.json")
    dialog = w.import_landmarks(doc)
    _choose_clip(dialog, "b", "priazn")  # another clip than the file's
    qtbot.mouseClick(dialog.import_button, Qt.MouseButton.LeftButton)
    assert dialog.isVisible() and dialog.message.isVisible()
    qtbot.wait(50)
    # Every row at least as tall as it asks to be: nothing squashed.
    for widget in (dialog.as_annotations, dialog.as_reference, dialog.frames):
        assert widget.height() >= widget.sizeHint().height(), widget
    m = dialog.message  # word-wrapped: as tall as its text at its width
    assert m.height() >= m.heightForWidth(m.width()), (m.height(), m.heightForWidth(m.width()))
    _choose_clip(dialog, "a", "pripzn")
    assert not dialog.message.isVisible()
    dialog.reject()
