"""Issue 15: the editor shows what another process changes in the open project."""

from __future__ import annotations

import repo_data
from aamcore.io.landmarks.pts import write_pts
from cli_tool import aamcore


def test_annotations_and_clips_added_by_another_process_appear(qtbot, window, project_dir, tmp_path):
    w = window
    store = w.session.store
    key = ("s1", "pripzn", 33)
    assert not store.is_annotated(w.session.key._replace(subject="s1", clip="pripzn", index=33))
    before = w.tree._items[("s1", "pripzn")].text(1)

    # A terminal beside the editor: aamcore import-landmarks adds an annotation.
    pts = repo_data.reference("s1", "pripzn")[33]
    f = tmp_path / "frame33.pts"
    write_pts(f, pts)
    aamcore("import-landmarks", project_dir, "--subject", "s1", "--clip", "pripzn", f, "--frames", "33")
    qtbot.waitUntil(lambda: store.is_annotated(w.session.key._replace(subject=key[0], clip=key[1], index=key[2])),
                    timeout=10_000)
    qtbot.waitUntil(lambda: w.tree._items[("s1", "pripzn")].text(1) != before, timeout=5_000)
    assert "another program" in w.statusBar().currentMessage()

    # ... and aamcore add-clip adds a clip: the tree lists it without reopening the project.
    aamcore("add-clip", project_dir, "--subject", "s1", repo_data.clip_path("s1", "lrbr4n"))
    qtbot.waitUntil(lambda: ("s1", "lrbr4n") in w.tree._items, timeout=10_000)
    assert "lrbr4n" in w.project.clip_names("s1")


def test_the_editors_own_saves_are_not_reloaded(qtbot, window):
    w = window
    reloads = []
    w.watcher.files_changed.connect(lambda: reloads.append("files"))
    w.watcher.manifest_changed.connect(lambda: reloads.append("manifest"))
    k = w.session.key
    w.session.goto(k._replace(index=k.index + 1))
    w.session.apply_suggestion(w.session.key, _suggestion(repo_data.reference(k.subject, k.clip)[k.index + 1]))
    w.session.accept()  # saved by the editor
    qtbot.wait(1500)  # longer than the watcher's settle time
    assert reloads == []


def _suggestion(points):
    from aamcore.steps.landmarks import Suggestion

    return Suggestion(points=points, confidence=1.0, kind="aam")
