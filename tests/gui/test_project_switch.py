"""Issue 14: opening another project rebuilds every step's state; no widget keeps the first one's data."""

from __future__ import annotations

SLOW = 120_000


# ------------------------------------------------------------------ project switch
def _texts(widget) -> list:
    """Every text a user can read in ``widget``: labels, buttons, combo items, tables, lists, plot titles."""
    from PySide6.QtWidgets import QAbstractButton, QComboBox, QLabel, QListWidget, QTableWidget, QTreeWidget

    out = []
    for w in [widget, *widget.findChildren(object)]:
        if isinstance(w, (QLabel, QAbstractButton)):
            out.append(w.text() + " " + w.toolTip())
        elif isinstance(w, QComboBox):
            out += [w.itemText(i) for i in range(w.count())]
        elif isinstance(w, QTableWidget):
            out += [w.item(r, c).text() for r in range(w.rowCount()) for c in range(w.columnCount())
                    if w.item(r, c) is not None]
        elif isinstance(w, QListWidget):
            out += [w.item(i).text() + " " + w.item(i).toolTip() for i in range(w.count())]
        elif isinstance(w, QTreeWidget):
            it = w.invisibleRootItem()
            stack = [it]
            while stack:
                n = stack.pop()
                out += [n.text(c) + " " + n.toolTip(c) for c in range(w.columnCount())]
                stack += [n.child(i) for i in range(n.childCount())]
    return out


def test_opening_another_project_shows_none_of_the_first(demo_window, qtbot, open_step, project_dir):
    from aamcore.project.project import Project

    w = demo_window
    demo = w.project
    # Visit every step and let each load what it shows (the demo's clips, pairs, mappings, plots).
    rs = open_step(w, "reference")
    qtbot.waitUntil(lambda: all(p.data is not None for p in rs.panels), timeout=SLOW)
    cs = open_step(w, "correspondences")
    qtbot.waitUntil(lambda: cs.cands is not None, timeout=SLOW)
    ts = open_step(w, "train")
    qtbot.waitUntil(lambda: ts.method_box.count() == 3, timeout=SLOW)
    ps = open_step(w, "export")
    qtbot.waitUntil(lambda: len(ps.cache.get(ps.selection(), {})) >= 2, timeout=SLOW)
    qtbot.waitUntil(lambda: "r = " in ps.plot_items["lip"].titleLabel.text, timeout=SLOW)
    open_step(w, "landmarks")
    w.session.goto(("s1", "bbaf2n", 3))
    qtbot.waitUntil(lambda: w.strip.strip_model.has_thumbnails("s1", "bbaf2n"), timeout=SLOW)

    # The second project: same subjects' names, other clips (s1 pripzn / swwv9a, s23 priazn).
    assert w.open_project(project_dir)
    other = Project.open(project_dir)
    gone = sorted(set(demo.clip_names("s1")) - set(other.clip_names("s1"))
                  | set(demo.clip_names("s23")) - set(other.clip_names("s23")))
    assert "bbaf2n" in gone and "lrwp9a" in gone
    qtbot.wait(200)
    for step in w.steps:  # every step, as built and refilled by the switch
        w.show_step([s.key for s in w.steps].index(step.key))
        qtbot.wait(100)
        texts = " | ".join(_texts(step) + _texts(w.tree) + _texts(w.statusBar()))
        for clip in gone:
            assert clip not in texts, f"{step.key} still shows the demo's clip {clip}"
    # What each step holds now is the second project's, or nothing yet.
    assert not ps.cache and ps.result_view.image() is None and ps.source_view.image() is None
    assert all("r = " not in ps.plot_items[s].titleLabel.text for s in ("eye", "lip", "chin"))
    qtbot.waitUntil(lambda: not cs.job.busy, timeout=SLOW)
    ids = [] if cs.ssim is None else list(cs.ssim.source_ids) + list(cs.ssim.target_ids)
    assert all(c in other.clip_names("s1") + other.clip_names("s23") for c, _ in ids)
    assert all(k[1] in other.clip_names(k[0]) for k in cs.thumbs)
    assert cs.pair_list.count() == 0
    assert not ts.mappings and not ts.results and ts.table.rowCount() == 0
    assert all(ts.images[p].image is None for p in ("upper", "lower", "texture"))
    assert all(p.data is None or p.subject in ("s1", "s23") for p in rs.panels)
    m = w.strip.strip_model
    assert ("s1", "bbaf2n") not in m.thumbs and m.clip in other.clip_names(m.subject)


def test_a_new_project_after_the_demo_shows_no_numbers_of_the_demo(demo_window, qtbot, open_step,
                                                                   new_project_dir):
    """The review's d0 -> d19 session: File > New project after a finished one showed the old
    project's candidate counts and δ, colour bars and plot scales, and the Preview's slider."""
    w = demo_window
    cs = open_step(w, "correspondences")
    qtbot.waitUntil(lambda: cs.cands is not None, timeout=SLOW)
    assert "median" in cs.counts_label.text() and "top" in cs.cand_title.text()
    ts = open_step(w, "train")
    qtbot.waitUntil(lambda: ts.method_box.count() == 3, timeout=SLOW)
    assert all(ts.bars[p].isVisible() for p in ts.bars)
    ps = open_step(w, "export")
    qtbot.waitUntil(lambda: "r = " in ps.plot_items["lip"].titleLabel.text, timeout=SLOW)
    assert ps.slider.maximum() > 0 and all(c.isVisible() for c in ps.cursors.values())

    assert w.open_project(new_project_dir)
    for key in ("correspondences", "train", "export"):
        open_step(w, key)
        qtbot.wait(100)
    assert cs.delta_label.text() == "δ = -" and cs.counts_label.text() == ""
    assert cs.cand_title.text() == "Target candidates"
    assert not any(ts.bars[p].isVisible() for p in ts.bars)
    for p in ts.plot_items.values():
        assert all("(x" not in p.getAxis(side).labelString() for side in ("left", "bottom"))
    assert ps.slider.maximum() == 0 and ps.frame_label.text() == "-"
    assert not ps.play_button.isEnabled() and not ps.slider.isEnabled()  # nothing to play
    assert not any(c.isVisible() for c in ps.cursors.values())
    assert not any(p.getAxis(side).style["showValues"] for p in ps.plot_items.values() for side in ("left", "bottom"))


def test_a_new_project_opened_on_the_correspondences_step_says_what_it_needs(demo_window, qtbot, open_step,
                                                                            new_project_dir):
    """Opening a project with nothing annotated while the Correspondences step showed started its
    SSIM anyway: the library refused it in an error dialog (with the project's path) instead of
    the step's Needs line."""
    from curator_gui import errors

    w = demo_window
    cs = open_step(w, "correspondences")
    qtbot.waitUntil(lambda: cs.cands is not None and not cs.job.busy, timeout=SLOW)
    assert w.open_project(new_project_dir)
    qtbot.wait(500)
    assert errors.ERRORS_SHOWN == [] and not cs.job.busy and "Failed" not in cs.job.label.text()
    assert cs.missing.isVisible() and cs.missing.text().startswith("Needs: ")
    assert "Landmarks step" in cs.missing.text() and str(new_project_dir) not in cs.missing.text()
