"""The batch queue of the Export dialog (issue 18): a real batch on a local Dask cluster.

The panel runs ``aamcore.steps.batch`` in a child process (``curator_gui.model.batch_run``)
with a cluster of 2 worker processes of its own; the cluster lives and dies with that
process, and every test waits for it to end (``shutdown`` in the teardown otherwise).
"""

from __future__ import annotations

import time

import psutil
import pytest
from PySide6.QtCore import QPoint, Qt

from aamcore.io.video.reader import probe
from curator_gui.model.batch_run import BatchTable, batch_options, parse_line

SLOW = 120_000  # ms: a batch on shared cores
UNSEEN = ("bbaf2n", "lrbr4n")  # the demo's unseen source clips


def click(qtbot, widget):
    assert widget.isEnabled(), f"{widget.text()} is disabled"
    qtbot.mouseClick(widget, Qt.MouseButton.LeftButton)


def batch_children() -> list:
    """Our child processes that run a batch (and, under them, its Dask workers)."""
    return [p for p in psutil.Process().children(recursive=True)
            if any("batch_run" in a for a in (p.cmdline() if p.is_running() else []))]


@pytest.fixture
def batch_dialog(demo_window, qtbot):
    """The batch window, opened the way a user does: Export dialog > Queue batch..."""
    from curator_gui.widgets.export_dialog import ExportDialog

    dlg = ExportDialog(demo_window.project, demo_window, clip="bbaf2n", method="sparse")
    qtbot.addWidget(dlg)
    dlg.show()
    click(qtbot, dlg.batch_button)
    batch = dlg.batch_dialog
    assert batch.isVisible() and not dlg.isVisible()
    yield batch
    batch.panel.shutdown(10_000)  # a test that failed mid-run: no Dask leftovers
    assert batch_children() == []


def wait_done(qtbot, panel, timeout=SLOW):
    qtbot.waitUntil(lambda: not panel.busy, timeout=timeout)
    return panel.outcome


def test_table_model_follows_events():
    t = BatchTable()
    t.update({"job": "a", "status": "queued", "info": {}})
    t.update({"job": "b", "status": "skipped", "info": {"inputs": {"clip": "y"}, "frames": 75, "output": "o"}})
    t.update({"job": "a", "status": "running", "info": {"done": 30, "total": 75}})
    assert t.rows["a"].status_text() == "running 30 / 75" and t.rows["b"].status_text() == "skipped (current)"
    assert t.fraction() == pytest.approx((30 / 75 + 1) / 2)
    t.update({"job": "a", "status": "failed", "info": {"inputs": {"clip": "x"}, "error": "x.mp4: broken"}})
    t.update({"job": "a", "status": "running", "info": {"done": 75, "total": 75}})  # late: ignored
    assert t.rows["a"].status_text() == "failed: x.mp4: broken" and t.rows["a"].clip == "x"
    assert t.summary() == "0 done, 1 skipped, 1 failed of 2"
    assert parse_line('job {"job": "a", "status": "done"}') == ("job", {"job": "a", "status": "done"})
    assert parse_line("cancelled batch cancelled: 1 of 2 jobs not done")[0] == "cancelled"
    assert parse_line("INFO distributed...") is None and parse_line("job {not json") is None
    assert batch_options(("a", "b"), None, ["sparse"])["clips"] == ["a", "b"]


def test_queue_two_clips_then_skip_then_cancel(batch_dialog, demo_window, demo_dir, qtbot, tmp_path):
    panel = batch_dialog.panel
    # Defaults: the unseen clips, the Export dialog's scene and method, target layout.
    o = panel.options()
    assert (o["clips"], o["onto"], o["methods"], o["layout"]) == ("unseen", ["lrwp9a"], ["sparse"], "target")
    panel.workers.setValue(2)
    t0 = time.monotonic()
    click(qtbot, panel.queue_button)
    assert panel.busy and not panel.queue_button.isEnabled() and panel.cancel_button.isEnabled()
    jobs = [f"{c}_sparse_on_lrwp9a" for c in UNSEEN]
    seen = set()
    qtbot.waitUntil(lambda: seen.update(panel.statuses().values()) or not panel.busy, timeout=SLOW)
    out = panel.outcome
    assert "jobs" in out, out
    assert panel.statuses() == dict.fromkeys(jobs, "done")
    assert "running" in seen or "queued" in seen  # it showed them on the way
    for j in jobs:
        info = probe(demo_dir / "exports" / f"{j}.mp4")
        assert info.n_frames == 75 and info.fps == pytest.approx(25.0)
        r = panel.row_of(j)
        assert panel.table.item(r, 5).text() == "done" and panel.table.item(r, 6).text() == "75"
    assert panel.table.rowCount() == 2 and "Finished" in panel.summary.text()
    assert panel.queue_button.isEnabled() and not panel.cancel_button.isEnabled()
    batch_dialog.resize(1280, 820)
    qtbot.wait(50)
    assert batch_dialog.grab().save(str(tmp_path / "14_batch.png"))  # docs/screenshots/14_batch.png
    first = time.monotonic() - t0

    # Again: both current, skipped (no cluster is even started).
    stamps = {j: (demo_dir / "exports" / f"{j}.mp4").stat().st_mtime_ns for j in jobs}
    click(qtbot, panel.queue_button)
    wait_done(qtbot, panel)
    assert panel.statuses() == dict.fromkeys(jobs, "skipped")
    assert panel.table.item(panel.row_of(jobs[0]), 5).text() == "skipped (current)"
    assert {j: (demo_dir / "exports" / f"{j}.mp4").stat().st_mtime_ns for j in jobs} == stamps

    # Side by side: new jobs; cancel once frames are being written.
    click(qtbot, panel.layout_side)
    click(qtbot, panel.queue_button)
    qtbot.waitUntil(lambda: any(s.status == "running" and s.done >= 5 for s in panel.table_state.rows.values()),
                    timeout=SLOW)
    with demo_window.project.writing("annotate", timeout=0):
        pass  # the editor's saves never wait for a running batch
    click(qtbot, panel.cancel_button)
    assert wait_done(qtbot, panel).get("cancelled"), panel.outcome
    status = panel.statuses()
    assert "cancelled" in status.values() and set(status.values()) <= {"cancelled", "done"}
    for j, s in status.items():
        path = demo_dir / "exports" / f"{j}.mp4"
        assert path.exists() == (s == "done"), (j, s)
    assert sorted((demo_dir / "exports").glob(".*.tmp")) == []  # nothing half-written
    assert "Cancelled" in panel.summary.text()
    assert batch_children() == []
    print(f"\nfirst batch {first:.1f} s")


def test_names_tick_on_a_click_and_videos_exported_by_hand_are_replaced_only_if_asked(batch_dialog, demo_dir, qtbot):
    """A GUI review: a click on a method's name turned it blue but left it unticked (the
    batch ran without it), and the batch replaced a video exported by hand, unasked."""
    from curator_gui import errors

    panel = batch_dialog.panel
    lst = panel.method_list
    item = next(lst.item(i) for i in range(lst.count()) if lst.item(i).text() == "ridge")
    rect = lst.visualItemRect(item)
    on_name = rect.center() + QPoint(rect.width() // 3, 0)  # on the name, right of the box
    qtbot.mouseClick(lst.viewport(), Qt.MouseButton.LeftButton, pos=on_name)
    assert item.checkState() == Qt.CheckState.Checked and "ridge" in panel.options()["methods"]
    qtbot.mouseClick(lst.viewport(), Qt.MouseButton.LeftButton, pos=on_name)
    assert item.checkState() == Qt.CheckState.Unchecked and "ridge" not in panel.options()["methods"]

    # bbaf2n onto lrwp9a by sparse, exported by hand under the batch's own name.
    mine = demo_dir / "exports" / "bbaf2n_sparse_on_lrwp9a.mp4"
    mine.parent.mkdir(exist_ok=True)
    mine.write_bytes(b"exported by hand")
    errors.ANSWERS[:] = [False]
    click(qtbot, panel.queue_button)
    assert errors.QUESTIONS_ASKED and "bbaf2n_sparse_on_lrwp9a.mp4" in errors.QUESTIONS_ASKED[-1]
    assert not panel.busy and "Not queued" in panel.summary.text()
    assert mine.read_bytes() == b"exported by hand"
