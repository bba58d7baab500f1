"""The editor's model and key bindings as plain Python: no window, no Qt."""

from __future__ import annotations

import numpy as np
import pytest

from aamcore.io.landmarks.pts import read_pts
from curator_gui import keymap
from curator_gui.model import EditorSession, FrameKey
from curator_gui.undo import QtUndoStack


@pytest.fixture
def session(project):
    s = EditorSession(project, QtUndoStack())
    s.goto(("s1", "pripzn", 5))
    return s


def disk(project, key):
    path = project.annotation_path(*key)
    return read_pts(path) if path.exists() else None


def test_model_imports_no_qt():
    import subprocess
    import sys

    code = "import sys, curator_gui.model, curator_gui.keymap; print([m for m in sys.modules if 'PySide6' in m])"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


def test_goto_shows_annotation_tracked_or_nothing(session, ref):
    assert session.doc.kind == "annotation"
    np.testing.assert_allclose(session.doc.points, ref("s1", "pripzn")[5], atol=1e-6)
    session.goto(("s1", "pripzn", 6))
    assert session.doc.kind == "none" and session.doc.points is None
    session.goto(("s1", "swwv9a", 3))
    assert session.doc.kind == "tracked"
    session.goto(("s1", "swwv9a", 21))  # lost by the tracker
    assert session.doc.kind == "none"


def test_navigation_bindings(session):
    keymap.next_frame(session)
    assert session.key == FrameKey("s1", "pripzn", 6)
    keymap.previous_frame(session)
    keymap.previous_frame(session)
    assert session.key.index == 4
    keymap.next_frame_10(session)
    assert session.key.index == 14
    keymap.last_frame(session)
    assert session.key.index == 74
    keymap.next_frame(session)  # clamped at the clip's end
    assert session.key.index == 74
    keymap.first_frame(session)
    assert session.key.index == 0
    keymap.next_unannotated(session)  # 0 is annotated, 1 is not
    assert session.key.index == 1
    keymap.next_clip(session)
    assert session.key == FrameKey("s1", "swwv9a", 0)
    keymap.previous_clip(session)
    assert session.key == FrameKey("s1", "pripzn", 0)
    # On from the source's last clip to the target's first, and a word at the end.
    said = []
    session.events.message.connect(said.append)
    keymap.next_clip(session)
    keymap.next_clip(session)
    assert session.key == FrameKey("s23", "priazn", 0)
    keymap.next_clip(session)
    assert session.key == FrameKey("s23", "priazn", 0) and said == ["This is the last clip"]


def test_move_undo_redo_autosaves(session, project):
    key = session.key
    orig = session.doc.points.copy()
    session.move_points([36], [orig[36] + [3.0, -2.0]])
    np.testing.assert_allclose(disk(project, key)[36], orig[36] + [3, -2], atol=1e-3)
    keymap.undo(session)
    np.testing.assert_allclose(disk(project, key), orig, atol=1e-3)
    keymap.redo(session)
    np.testing.assert_allclose(disk(project, key)[36], orig[36] + [3, -2], atol=1e-3)


def test_group_move_is_one_command_and_nudges_merge(session, project):
    stack = session.undo_stack
    orig = session.doc.points.copy()
    session.select([48, 49, 50])
    session.move_points([48, 49, 50], orig[[48, 49, 50]] + 4.0)
    assert stack.count() == 1
    keymap.nudge_right(session)
    keymap.nudge_right(session)
    keymap.nudge_down(session)
    assert stack.count() == 2  # three nudges of the same selection: one step
    np.testing.assert_allclose(disk(project, session.key)[48], orig[48] + [6, 5], atol=1e-3)
    keymap.undo(session)
    np.testing.assert_allclose(disk(project, session.key)[48], orig[48] + 4, atol=1e-3)
    keymap.undo(session)
    np.testing.assert_allclose(disk(project, session.key), orig, atol=1e-3)


def test_editing_a_tracked_frame_promotes_it_and_undo_demotes(session, project):
    session.goto(("s1", "swwv9a", 3))
    key = session.key
    assert disk(project, key) is None
    p = session.doc.points.copy()
    session.move_points([30], [p[30] + 2])
    assert session.doc.kind == "annotation"
    np.testing.assert_allclose(disk(project, key)[30], p[30] + 2, atol=1e-3)
    np.testing.assert_allclose(disk(project, key)[0], p[0], atol=1e-3)
    keymap.undo(session)
    assert disk(project, key) is None and session.doc.kind == "tracked"


def test_accept_tracked(session, project, ref):
    session.goto(("s1", "swwv9a", 4))
    keymap.accept(session)
    assert session.doc.kind == "annotation"
    np.testing.assert_allclose(disk(project, session.key), ref("s1", "swwv9a")[4], atol=1e-3)


def test_copy_previous_and_undo_jumps_back(session, project, ref):
    session.goto(("s1", "pripzn", 7))
    keymap.copy_previous(session)
    np.testing.assert_allclose(disk(project, session.key), ref("s1", "pripzn")[5], atol=1e-3)
    keymap.next_frame(session)
    keymap.undo(session)  # undo shows the frame it changes
    assert session.key.index == 7 and disk(project, session.key) is None


def test_copy_previous_crosses_clips(session, project, ref):
    session.goto(("s1", "swwv9a", 0))
    keymap.copy_previous(session)  # the last annotation of the clip before (pripzn:10)
    np.testing.assert_allclose(disk(project, session.key), ref("s1", "pripzn")[10], atol=1e-3)


def test_delete_annotation_undoable(session, project):
    key = session.key
    keymap.delete_annotation(session)
    assert disk(project, key) is None and session.doc.kind == "none"
    keymap.undo(session)
    assert disk(project, key) is not None


def test_points_dragged_off_the_image_are_clamped(session, project):
    session.move_points([0], [[-500.0, 9000.0]])
    x, y = disk(project, session.key)[0]
    assert x == pytest.approx(0.0, abs=1e-3) and y == pytest.approx(287.0, abs=1e-3)


def test_selection_bindings(session):
    keymap.select_all(session)
    assert session.doc.selection == set(range(68))
    keymap.clear_selection(session)
    assert session.doc.selection == set()
    session.select([1, 2])
    session.select([2, 3], add=True)
    assert session.doc.selection == {1, 3}


def test_suggestion_shown_then_accepted(project, ref):
    class Sugg:
        def __init__(self, points):
            self.points, self.confidence, self.kind = points, 0.8, "aam"

    calls = []

    def suggester(key, done):
        calls.append(key)
        done(key, Sugg(ref("s1", "pripzn")[key.index] + 1.0))

    s = EditorSession(project, QtUndoStack(), suggester=suggester)
    s.goto(("s1", "pripzn", 20))
    keymap.suggest(s)
    assert calls == [FrameKey("s1", "pripzn", 20)]
    assert s.doc.kind == "suggestion" and s.doc.confidence == 0.8
    assert "confidence 0.80" in s.state_text() and not s.state_text().startswith("Lost")
    assert disk(project, s.key) is None  # not saved until corrected or accepted
    # On a frame the tracker lost (swwv9a 20-22 in the small project) the line says so first.
    s.goto(("s1", "swwv9a", 21))
    keymap.suggest(s)
    assert s.doc.kind == "suggestion" and s.state_text().startswith("Lost by the tracker. ")
    s.goto(("s1", "pripzn", 20))
    keymap.accept(s)
    np.testing.assert_allclose(disk(project, s.key), ref("s1", "pripzn")[20] + 1, atol=1e-3)
    keymap.undo(s)
    assert s.doc.kind == "suggestion"  # the suggestion is back for another try


def test_suggestion_errors_become_messages(project):
    from aamcore.errors import ModelError

    errors = []
    s = EditorSession(project, QtUndoStack(),
                      suggester=lambda key, done: done(key, ModelError("s1: no model, annotate 10 frames")))
    s.events.error.connect(errors.append)
    s.goto(("s1", "pripzn", 20))
    keymap.suggest(s)
    assert [str(e) for e in errors] == ["s1: no model, annotate 10 frames"]
    assert not s.busy_suggesting


def test_without_suggester_suggest_is_a_message(session):
    msgs = []
    session.events.message.connect(msgs.append)
    keymap.suggest(session)
    assert "no suggester" in msgs[-1] and "main window" in msgs[-1]


def test_view_bindings_are_requests(session):
    got = []
    session.events.request.connect(got.append)
    keymap.fit_to_face(session)
    keymap.zoom_in(session)
    keymap.zoom_out(session)
    keymap.toggle_help(session)
    keymap.toggle_numbers(session)
    assert got == ["fit", "zoom_in", "zoom_out", "help", "numbers"]


def test_every_binding_has_unique_keys_and_help():
    seen = {}
    for b in keymap.BINDINGS:
        assert b.help and b.keys
        for k in b.keys:
            assert k not in seen, f"{k} bound to {seen.get(k)} and {b.name}"
            seen[k] = b.name


def test_undo_stack_merges(qapp):
    class C:
        def __init__(self, g, v, log):
            self.g, self.v, self.log, self.text = g, v, log, "c"

        def redo(self):
            self.log.append(self.v)

        def undo(self):
            self.log.append(-self.v)

        def id(self):
            return 1 if self.g else -1

        def merge_with(self, o):
            if o.g != self.g:
                return False
            self.v = o.v
            return True

    log = []
    st = QtUndoStack()
    st.push(C(1, 1, log))
    st.push(C(1, 2, log))
    st.push(C(None, 3, log))
    assert st.count() == 2
    st.undo()
    st.undo()
    assert log == [1, 2, 3, -3, -2] and not st.can_undo()


def test_gui_md_lists_every_shortcut():
    from pathlib import Path

    text = (Path(__file__).resolve().parents[2] / "docs" / "GUI.md").read_text()
    section = text.split("### Keys", 1)[1].split("\n## ", 1)[0]
    documented = set()
    for line in section.splitlines():
        if line.startswith("| ") and not line.startswith("| keys"):
            documented |= {k.strip() for k in line.split("|")[1].split(" / ")}
    for b in keymap.BINDINGS:
        for k in b.keys:
            assert k in documented, f"{k} ({b.name}) is missing from the keys table of docs/GUI.md"
