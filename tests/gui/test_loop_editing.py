"""Editing items of issue 14 and the loop's session verbs (issue 16), on the Qt-free session:
face-part selection, scale / rotate about the centre, S never replaces an annotation
without asking, the rest follows a drag, predict on a new frame, next frame to check."""

import numpy as np
import pytest

from aamcore.io.landmarks.formats import read_pts
from aamcore.project.store import save_track
from curator_gui import keymap
from curator_gui.model.session import PARTS, EditorSession, part_of, transform_about_centre
from curator_gui.model.store import FrameKey
from curator_gui.undo import QtUndoStack


def disk(project, key):
    path = project.annotation_path(*key)
    return read_pts(path) if path.exists() else None


@pytest.fixture
def session(project):
    s = EditorSession(project, QtUndoStack())
    s.goto(("s1", "pripzn", 5))
    return s


def test_part_keys_and_double_click_select_a_part(session):
    keymap.select_mouth(session)
    assert session.doc.selection == set(range(48, 68))
    keymap.select_jaw(session)
    assert session.doc.selection == set(range(17))
    keymap.select_brows(session)
    assert session.doc.selection == set(range(17, 27))
    keymap.select_nose(session)
    assert session.doc.selection == set(range(27, 36))
    keymap.select_eyes(session)
    assert session.doc.selection == set(range(36, 48))
    keymap.select_eyes(session)
    assert session.doc.selection == set(PARTS["right_eye"])
    keymap.select_eyes(session)
    assert session.doc.selection == set(PARTS["left_eye"])
    keymap.select_eyes(session)
    assert session.doc.selection == set(range(36, 48))
    session.select_part_of(50)  # what a double-click on point 50 does
    assert session.doc.selection == set(PARTS["mouth"]) and part_of(8) == "jaw"


def test_scale_and_rotate_about_the_centre_one_undo_step(session, project):
    before = session.doc.points.copy()
    keymap.select_mouth(session)
    mouth = before[48:68]
    keymap.scale_up(session)
    keymap.scale_up(session)
    after = disk(project, session.key)
    np.testing.assert_allclose(after[48:68].mean(0), mouth.mean(0), atol=1e-3)
    r0 = np.linalg.norm(mouth - mouth.mean(0), axis=1)
    r1 = np.linalg.norm(after[48:68] - mouth.mean(0), axis=1)
    np.testing.assert_allclose(r1, r0 * 1.05**2, atol=2e-3)
    np.testing.assert_allclose(after[:48], before[:48], atol=1e-3)  # only the selection moves
    keymap.rotate_clockwise(session)
    rot = disk(project, session.key)[48:68]
    a = np.deg2rad(2.0)
    np.testing.assert_allclose(rot, transform_about_centre(after[48:68], 1.0, a), atol=2e-3)
    keymap.undo(session)  # scale, scale, rotate on one selection: one undo step
    np.testing.assert_allclose(disk(project, session.key), before, atol=1e-3)
    session.clear_selection()
    msgs = []
    session.events.message.connect(msgs.append)
    keymap.scale_up(session)
    assert "Select two or more points" in msgs[-1]


class Sugg:
    def __init__(self, points, kind="aam"):
        self.points, self.confidence, self.kind = points, 0.9, kind


def test_suggest_on_an_annotated_frame_asks_first(project, ref):
    asked = []
    answer = {"yes": False}

    def confirm(question, on_yes):
        asked.append(question)
        if answer["yes"]:
            on_yes()

    pts = ref("s1", "pripzn")
    s = EditorSession(project, QtUndoStack(), suggester=lambda key, done: done(key, Sugg(pts[key.index] + 3)))
    s.confirm = confirm
    s.goto(("s1", "pripzn", 5))
    hand = disk(project, s.key).copy()
    keymap.suggest(s)  # the user says no: the annotation stays
    assert len(asked) == 1 and "Replace the annotation of pripzn:5" in asked[0]
    np.testing.assert_allclose(disk(project, s.key), hand, atol=1e-3)
    s.confirm = None  # no way to ask: never replaced
    keymap.suggest(s)
    np.testing.assert_allclose(disk(project, s.key), hand, atol=1e-3)
    s.confirm = confirm
    answer["yes"] = True
    keymap.suggest(s)
    np.testing.assert_allclose(disk(project, s.key), hand + 3, atol=1e-3)
    keymap.undo(s)
    np.testing.assert_allclose(disk(project, s.key), hand, atol=1e-3)


def test_the_rest_follows_a_drag_on_a_prediction(project, ref):
    truth = ref("s1", "pripzn")[30]
    shifted = truth + [6.0, -4.0]  # a prediction off by a translation
    s = EditorSession(project, QtUndoStack(), suggester=lambda key, done: done(key, Sugg(shifted.copy())))
    s.complete_rest = True
    s.goto(("s1", "pripzn", 30))
    keymap.suggest(s)
    assert s.doc.kind == "suggestion"
    s.move_points([36], [truth[36]])
    s.move_points([45], [truth[45]])
    got = disk(project, s.key)
    # two dragged points place the face: the others follow most of the way (7.2 px off before)
    assert np.linalg.norm(got - truth, axis=1).mean() < 0.5 * np.hypot(6, 4)
    np.testing.assert_allclose(got[[36, 45]], truth[[36, 45]], atol=1e-3)
    # a point dragged off the image is held at its edge and moves nothing else
    w, _ = s.image_size()
    before = disk(project, s.key)
    s.move_points([17], [[w + 300.0, before[17, 1]]])
    got = disk(project, s.key)
    assert got[17, 0] == w - 1
    np.testing.assert_allclose(np.delete(got, 17, 0), np.delete(before, 17, 0), atol=1e-9)
    # on an annotation (outside a correction pass) a drag moves only that point
    s.goto(("s1", "pripzn", 5))
    before = s.doc.points.copy()
    s.move_points([8], [before[8] + 2])
    np.testing.assert_allclose(disk(project, s.key)[:8], before[:8], atol=1e-3)


def test_moving_to_an_empty_frame_asks_for_a_prediction(project, ref):
    calls = []
    s = EditorSession(project, QtUndoStack(), suggester=lambda key, done: (calls.append(key), done(key, Sugg(ref(
        "s1", "pripzn")[key.index], "flow"))))
    s.auto_predict = True
    s.goto(("s1", "pripzn", 5))  # annotated: nothing asked
    s.goto(("s1", "pripzn", 6))
    assert calls == [FrameKey("s1", "pripzn", 6)] and s.doc.kind == "suggestion" and s.doc.source == "flow"
    assert "optical flow" in s.state_text()
    s.goto(("s1", "swwv9a", 3))  # tracked: the fit is shown, nothing asked
    assert len(calls) == 1


def test_next_to_check_goes_worst_first_and_skips_annotations(project, ref):
    from aamcore.fitting.tracking import Track

    t = Track.from_points(ref("s1", "swwv9a"))
    t.score = np.linspace(0, 0.9, 75)
    t.score[40] = 0.99
    t.lost[60] = True
    save_track(project, "s1", "swwv9a", t)
    s = EditorSession(project, QtUndoStack())
    s.goto(("s1", "pripzn", 0))
    keymap.next_to_check(s)
    assert s.key == FrameKey("s1", "swwv9a", 60)  # lost first
    keymap.next_to_check(s)
    assert s.key == FrameKey("s1", "swwv9a", 40)
    keymap.accept(s)  # promoting the checked tracked frame makes it an annotation
    assert disk(project, s.key) is not None and s.doc.kind == "annotation"
    keymap.next_to_check(s)
    assert s.key == FrameKey("s1", "swwv9a", 74)
    s.tracks_changed()  # a new track: a new pass
    keymap.next_to_check(s)
    assert s.key == FrameKey("s1", "swwv9a", 60)


def test_suggested_frames_list_and_next_suggested(session, ref):
    session.set_suggested([{"clip": "pripzn", "frame": 5}, {"clip": "swwv9a", "frame": 12}])
    keymap.next_suggested(session)  # pripzn:5 is annotated already
    assert session.key == FrameKey("s1", "swwv9a", 12)
