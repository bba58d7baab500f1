"""Issue 14: every step shows what it needs; lost frames are visible; actions say why they are disabled."""

from __future__ import annotations

import numpy as np

from curator_gui.model.readiness import (
    build_blocker,
    landmarks_blocker,
    preview_blocker,
    project_status,
    train_blocker,
)
from curator_gui.model.store import LOST


def test_status_names_the_rules_of_a_model(project, ref):
    """The small project: s1 has 3 annotated frames of 5, s23 none; a frame repeated does not count as variety."""
    st = project_status(project)
    s1, s23 = st.subjects
    assert (s1.annotated, s23.annotated) == (3, 0)
    why = build_blocker(st)
    assert "s1: 3 of 5 annotated frames needed: annotate 2 more in the Landmarks step" in why
    assert "s23: 0 of 5" in why and "aamcore" not in why
    assert train_blocker(st) == why and landmarks_blocker(st) == why
    assert "Train" in preview_blocker(st) or "annotate" in preview_blocker(st)
    # s1 swwv9a: tracked with 3 lost frames.
    c = st.clip("s1", "swwv9a")
    assert c.tracked and c.lost == 3 and s1.lost == 3
    # Five copies of one shape: enough frames, but no variety (the library would refuse them).
    pts = ref("s23", "priazn")
    for i in range(5):
        project.set_annotation("s23", "priazn", i, pts[0] + i)  # moved, not changed
    s23 = project_status(project).target
    assert s23.enough_frames and not s23.varied
    assert "do not vary in the upper and lower face" in s23.build_blocker()
    for i in range(5):
        project.set_annotation("s23", "priazn", i, pts[10 * i])
    assert project_status(project).target.build_blocker() is None
    # One frame is one frame (the review read "1 annotated frames" in the side panel).
    for i in (5, 10):
        project.delete_annotation("s1", "pripzn", i)
    lines = dict((text, ok) for ok, text in project_status(project).source.lines())
    assert lines.get("1 annotated frame (need 5)") is False


def test_lost_frames_show_in_the_tree_and_the_strip(window, qtbot):
    w = window
    item = w.tree._items[("s1", "swwv9a")]
    assert item.text(1) == "0 / 75 · 3 lost"
    assert "3 frames lost" in item.toolTip(1) and "build and track again" in item.toolTip(1)
    w.session.goto(("s1", "swwv9a", 20))
    m = w.strip.strip_model
    assert [m.states[i] for i in (19, 20, 21, 22, 23)] == ["tracked", LOST, LOST, LOST, "tracked"]
    assert "lost by the tracker" in m.data(m.index(20), role=3)  # ToolTipRole
    # The side panel: per subject, what the workflow has and lacks.
    text = w.status_panel.text()
    assert "3 annotated frames (need 5)" in text and "1/2 clips tracked, 3 lost frames" in text
    assert "0 accepted pairs" in text


def test_the_strip_tells_an_annotated_frame_from_a_well_tracked_one(qtbot):
    # The review saw both with a green bar (52, 199, 89 against 48, 209, 88).
    from PySide6.QtCore import QPoint

    from curator_gui.widgets.browser import ANNOTATED, THUMB_H, TRACKED, FrameStrip

    strip = FrameStrip()
    qtbot.addWidget(strip)
    strip.resize(420, strip.height())
    strip.strip_model.set_clip("s1", "c", [ANNOTATED, TRACKED, TRACKED])
    strip.strip_model.set_quality("s1", "c", [0.1, 0.1, 1.2], [False, False, True])
    strip.show()
    qtbot.waitExposed(strip)
    image = strip.viewport().grab().toImage()

    def bar(i):
        r = strip.visualRect(strip.strip_model.index(i))
        c = image.pixelColor(QPoint(r.center().x(), r.top() + 4 + THUMB_H + 5))  # mid-bar
        return np.array([c.red(), c.green(), c.blue()])

    annotated, good, lost = bar(0), bar(1), bar(2)
    assert np.abs(annotated - good).sum() > 150, (annotated, good)
    assert good[1] > 150 and good[0] < 120  # green: a trusted fit
    assert lost[0] > 200 and lost[1] < 100  # red: lost


def test_steps_disable_their_actions_and_say_why(window, qtbot, open_step):
    w = window
    assert not w.act_build.isEnabled() and "annotate 2 more" in w.act_build.toolTip()
    rs = open_step(w, "reference")
    assert not rs.prepare_button.isEnabled() and "annotate 2 more" in rs.prepare_button.toolTip()
    assert rs.needs.isVisible() and rs.needs.text().startswith("Needs: ")
    cs = open_step(w, "correspondences")
    assert not cs.compute_button.isEnabled() and not cs.auto_button.isEnabled()
    assert cs.missing.isVisible() and "Landmarks step" in cs.missing.text()
    assert cs.job.busy is False  # nothing started that could only fail
    ts = open_step(w, "train")
    assert not ts.train_button.isEnabled() and "Landmarks step" in ts.train_button.toolTip()
    ps = open_step(w, "export")
    assert not ps.export_button.isEnabled() and ps.missing.text().startswith("Needs: ")
    # Annotating the missing frames through the editor enables the build (status refreshed after edits).
    w.show_step(0)
    pts = np.asarray(w.project.annotation("s1", "pripzn", 0))
    for k, i in enumerate((20, 30)):
        w.session.store.set(type(w.session.key)("s1", "pripzn", i), pts + 3 * (k + 1))
    for i in range(5):
        w.session.store.set(type(w.session.key)("s23", "priazn", i * 10),
                            np.asarray(w.project.annotation("s1", "pripzn", (0, 5, 10, 20, 30)[i])))
    qtbot.waitUntil(lambda: w.act_build.isEnabled(), timeout=5_000)
    assert "Build models" in w.act_build.toolTip()


def test_out_of_date_is_judged_by_content_not_file_times(demo_dir):
    """A copied project (new file times in any order) is not out of date; a changed annotation is.

    The prepared demo's models and tracks were made by ``build_subject`` / ``track_subject``,
    which record what they were made from (``store.record_inputs``).
    """
    import os

    from aamcore.project.project import Project
    from aamcore.project.store import inputs_path

    p = Project.open(demo_dir)
    assert inputs_path(p.model_path("s23")).name == "s23.aam.inputs.json"
    st = project_status(p)
    assert not st.target.model_stale and not st.clip("s23", "lrwp9a").stale
    assert not st.clip("s1", "bbaf2n").stale
    # What cp -r, unzip or a git checkout do: every annotation newer than the model and tracks.
    later = p.model_path("s23").stat().st_mtime + 3600
    for clip in p.clip_names("s23"):
        for i in p.annotated_indices("s23", clip):
            os.utime(p.annotation_path("s23", clip, i), (later, later))
    st = project_status(p)
    assert not st.target.model_stale and not st.clip("s23", "lrwp9a").stale
    # A real change of one annotation of lrwp9a: the model and that clip's track are out of date.
    i = p.annotated_indices("s23", "lrwp9a")[0]
    pts = p.annotation("s23", "lrwp9a", i)
    p.set_annotation("s23", "lrwp9a", i, pts + [1.0, 0.0])
    st = project_status(p)
    assert st.target.model_stale and st.clip("s23", "lrwp9a").stale
    assert not st.source.model_stale and not st.clip("s1", "bbaf2n").stale
    # Put back as it was: up to date again (the content is what the model was built from).
    p.set_annotation("s23", "lrwp9a", i, pts)
    st = project_status(p)
    assert not st.target.model_stale and not st.clip("s23", "lrwp9a").stale
    # A rebuilt source model makes its tracks out of date, not the target's.
    p.model_path("s1").write_bytes(p.model_path("s1").read_bytes() + b"\0")
    st = project_status(p)
    assert st.clip("s1", "bbaf2n").stale and not st.clip("s23", "lrwp9a").stale


def test_the_needs_line_says_why_frames_lack_landmarks():
    """The review: "no landmarks on every frame yet" while the panel beside it said 1/1 clips
    tracked; the track was only older than the last annotation. Each reason is named."""
    from curator_gui.model.readiness import ClipStatus, ProjectStatus, SubjectStatus

    def subject(name, model=True, tracked=True, stale=False):
        clip = ClipStatus(name, name[:3], 250, 6, tracked=tracked, stale=stale, lost=1 if tracked else 0)
        return SubjectStatus(name, "source", 6, True, True, model=model, model_stale=stale, clips=[clip])

    def needs(src):
        return landmarks_blocker(ProjectStatus(src, subject("d12person"), 0, [], {}))

    assert needs(subject("d3person")) is None
    assert needs(subject("d3person", stale=True)) == (
        "d3person: annotations changed since d3p was tracked: use Build models and track clips (Reference step)")
    assert "d3person: d3p not tracked yet" in needs(subject("d3person", tracked=False))
    assert "d3person: no model yet" in needs(subject("d3person", model=False, tracked=False))
    lines = [text for _, text in subject("d3person", stale=True).lines()]
    assert "1/1 clips tracked, 1 lost frame (annotations changed since: track again)" in lines
