"""The batch queue (issue 18): many transfers as ``aamcore batch`` runs them, from the Export dialog.

:class:`BatchPanel` chooses what ``aamcore batch`` takes (source clips: unseen, all or
a chosen list; target scenes; methods; layout; local workers), runs it in a child
process (:mod:`curator_gui.model.batch_run`: ``aamcore.steps.batch`` on a local Dask
cluster) and shows every job's status as it changes (queued, running with its
frames, done, skipped as current, failed with its one-line message, cancelled),
then the results table ``exports/batch.json``.  Cancel stops the running jobs at
their next frame; their temporary files are deleted, so no half-written video is
left.  :class:`BatchDialog` holds the panel in a window of its own that stays
open while you go on editing (:func:`show_batch_dialog`).

No algorithm here: the plan and the run are the library's, the table's state is
:class:`curator_gui.model.batch_run.BatchTable` (Qt-free).
"""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path

from PySide6.QtCore import QProcess, Qt, Signal
from PySide6.QtGui import QColor
from PySide6.QtWidgets import (
    QAbstractItemView,
    QApplication,
    QButtonGroup,
    QDialog,
    QGroupBox,
    QHBoxLayout,
    QHeaderView,
    QLabel,
    QListWidget,
    QListWidgetItem,
    QProgressBar,
    QPushButton,
    QRadioButton,
    QSpinBox,
    QTableWidget,
    QTableWidgetItem,
    QVBoxLayout,
    QWidget,
)

from aamcore.errors import AamError
from aamcore.steps.batch import plan_jobs, unrecorded_outputs
from aamcore.steps.transfer import transfer_methods
from curator_gui.errors import ask
from curator_gui.model.batch_run import BatchTable, batch_options, command, parse_line
from curator_gui.workers import python_child, read_events

COLUMNS = ("Job", "Clip", "Onto", "Method", "Layout", "Status", "Frames", "Seconds")
STATUS_COLOURS = {"queued": "#8e8e93", "running": "#0a84ff", "done": "#34c759", "skipped": "#30b0c7",
                  "failed": "#ff3b30", "cancelled": "#ff9f0a"}
#: How long closing the window waits for a cancelled batch to clean up before killing it.
SHUTDOWN_MS = 30000


def _check_list(names, checked=()) -> QListWidget:
    lst = QListWidget()
    for n in names:
        it = QListWidgetItem(n)
        it.setData(Qt.ItemDataRole.UserRole, n)
        it.setFlags(it.flags() | Qt.ItemFlag.ItemIsUserCheckable)
        it.setCheckState(Qt.CheckState.Checked if n in checked else Qt.CheckState.Unchecked)
        lst.addItem(it)
    lst.setMaximumHeight(150)
    # A click on the name ticks it as a click on the box does: a list of check boxes, not a
    # selection (a name turned blue and stayed unticked, and the batch ran without it).
    lst.setSelectionMode(QListWidget.SelectionMode.NoSelection)
    pressed: dict = {}
    lst.itemPressed.connect(lambda it: pressed.update(item=it, state=it.checkState()))

    def clicked(it):
        if pressed.get("item") is it and it.checkState() == pressed.get("state"):  # not on the box
            on = it.checkState() == Qt.CheckState.Checked
            it.setCheckState(Qt.CheckState.Unchecked if on else Qt.CheckState.Checked)

    lst.itemClicked.connect(clicked)
    return lst


def checked(lst: QListWidget) -> list:
    """The names ticked in a list, in its order."""
    return [lst.item(i).data(Qt.ItemDataRole.UserRole) for i in range(lst.count())
            if lst.item(i).checkState() == Qt.CheckState.Checked]


def set_checked(lst: QListWidget, names) -> None:
    """Tick exactly ``names``."""
    for i in range(lst.count()):
        it = lst.item(i)
        on = it.data(Qt.ItemDataRole.UserRole) in set(names)
        it.setCheckState(Qt.CheckState.Checked if on else Qt.CheckState.Unchecked)


class BatchPanel(QWidget):
    """Queue a batch of transfers and follow it.

    Parameters
    ----------
    project : aamcore.project.project.Project
    onto, method, layout : str, optional
        Initial choices (the Export dialog's): one target scene, one method.

    Signals
    -------
    finished(dict)
        The batch ended: run_batch's result, or ``{"cancelled": message}`` /
        ``{"error": message}``.
    """

    finished = Signal(dict)

    def __init__(self, project, parent=None, onto=None, method=None, layout="target"):
        super().__init__(parent)
        self.project = project
        self.table_state = BatchTable()
        self.process: QProcess | None = None
        self.outcome: dict | None = None
        self.dashboard: str | None = None
        self._buffer = ""
        lay = QVBoxLayout(self)
        # What aamcore batch takes, side by side: --clips, --onto, --methods; then --layout, --workers.
        lists = QHBoxLayout()

        # Source clips: unseen / all / a chosen list (the chosen list's ticks; the others' shown greyed).
        src = project.source
        unseen = project.unseen_clips(src)
        clips_box = QGroupBox(f"Source clips ({src})")
        crow = QVBoxLayout(clips_box)
        radios = QHBoxLayout()
        self.clips_unseen = QRadioButton(f"unseen ({len(unseen)})")
        self.clips_all = QRadioButton(f"all ({len(project.clip_names(src))})")
        self.clips_chosen = QRadioButton("chosen")
        self._clip_mode = QButtonGroup(self)
        for b in (self.clips_unseen, self.clips_all, self.clips_chosen):
            self._clip_mode.addButton(b)
            radios.addWidget(b)
        radios.addStretch(1)
        (self.clips_unseen if unseen else self.clips_all).setChecked(True)
        self.clip_list = _check_list(project.clip_names(src), unseen)
        self.clip_list.setEnabled(False)
        self.clips_chosen.toggled.connect(self.clip_list.setEnabled)
        crow.addLayout(radios)
        crow.addWidget(self.clip_list)
        lists.addWidget(clips_box, 3)

        # Target scenes (--onto): the Export dialog's scene, else the target's first clip.
        scenes = project.clip_names(project.target)
        scene = (onto or "").partition(":")[0]
        onto_box = QGroupBox(f"Onto: target scenes ({project.target})")
        QVBoxLayout(onto_box).addWidget(
            onto_list := _check_list(scenes, [scene if scene in scenes else scenes[0]] if scenes else []))
        self.onto_list = onto_list
        lists.addWidget(onto_box, 2)

        # Methods (--methods): the trained ones; the Export dialog's (else the project's default) ticked.
        trained = transfer_methods(project) or [project.settings.get("default_method", "sparse")]
        first = method if method in trained else project.settings.get("default_method", trained[0])
        methods_box = QGroupBox("Methods")
        QVBoxLayout(methods_box).addWidget(method_list := _check_list(trained, [first]))
        self.method_list = method_list
        lists.addWidget(methods_box, 2)
        lay.addLayout(lists)

        orow = QHBoxLayout()
        orow.addWidget(QLabel("Layout"))
        self.layout_target = QRadioButton("target only")
        self.layout_side = QRadioButton("side by side (source | result)")
        self._layouts = QButtonGroup(self)
        self._layouts.addButton(self.layout_target)
        self._layouts.addButton(self.layout_side)
        (self.layout_side if layout == "side-by-side" else self.layout_target).setChecked(True)
        orow.addWidget(self.layout_target)
        orow.addWidget(self.layout_side)
        orow.addSpacing(24)
        orow.addWidget(QLabel("Local Dask cluster"))
        self.workers = QSpinBox()
        self.workers.setRange(1, max(1, os.cpu_count() or 1) * 4)
        self.workers.setValue(max(1, os.cpu_count() or 1))
        self.workers.setSuffix(" worker processes")
        self.workers.setToolTip("The default is one worker process per core (aamcore batch --workers)")
        orow.addWidget(self.workers)
        orow.addStretch(1)
        lay.addLayout(orow)

        note = QLabel("Each job writes exports/CLIP_METHOD_on_SCENE.mp4; a job whose video is current "
                      "(same clip, track, model, mapping and settings) is skipped. "
                      "Results: exports/batch.json and .csv.")
        note.setWordWrap(True)
        note.setStyleSheet("color: #8e8e93; font-size: 11px;")
        lay.addWidget(note)

        brow = QHBoxLayout()
        self.queue_button = QPushButton("Queue batch")
        self.queue_button.clicked.connect(self.queue)
        self.cancel_button = QPushButton("Cancel batch")
        self.cancel_button.clicked.connect(self.cancel)
        self.cancel_button.setEnabled(False)
        self.bar = QProgressBar()
        self.bar.setRange(0, 1000)
        self.bar.setValue(0)
        self.bar.setTextVisible(False)
        self.bar.setMaximumHeight(14)
        brow.addWidget(self.queue_button)
        brow.addWidget(self.cancel_button)
        brow.addWidget(self.bar, 1)
        lay.addLayout(brow)
        self.summary = QLabel("Nothing queued yet")
        self.summary.setWordWrap(True)
        self.summary.setTextInteractionFlags(Qt.TextInteractionFlag.TextSelectableByMouse)
        lay.addWidget(self.summary)

        self.table = QTableWidget(0, len(COLUMNS))
        self.table.setHorizontalHeaderLabels(COLUMNS)
        self.table.verticalHeader().hide()
        self.table.setEditTriggers(QAbstractItemView.EditTrigger.NoEditTriggers)
        self.table.setSelectionBehavior(QAbstractItemView.SelectionBehavior.SelectRows)
        head = self.table.horizontalHeader()
        for c in range(len(COLUMNS)):
            head.setSectionResizeMode(c, QHeaderView.ResizeMode.ResizeToContents)
        head.setSectionResizeMode(COLUMNS.index("Status"), QHeaderView.ResizeMode.Stretch)
        lay.addWidget(self.table, 1)
        app = QApplication.instance()
        if app is not None:  # quitting the editor cancels the batch cleanly first
            app.aboutToQuit.connect(self.shutdown)

    # ---------------------------------------------------------------- values
    def options(self) -> dict:
        """What ``aamcore batch`` takes, from the controls (:func:`batch_options`)."""
        if self.clips_unseen.isChecked():
            clips = "unseen"
        elif self.clips_all.isChecked():
            clips = "all"
        else:
            clips = checked(self.clip_list)
        return batch_options(clips, checked(self.onto_list), checked(self.method_list),
                             "side-by-side" if self.layout_side.isChecked() else "target", self.workers.value())

    @property
    def busy(self) -> bool:
        return self.process is not None

    def problem(self) -> str | None:
        """Why the batch cannot be queued as chosen (None when it can)."""
        o = self.options()
        if isinstance(o["clips"], list) and not o["clips"]:
            return "Tick at least one source clip"
        if not o["onto"]:
            return "Tick at least one target scene"
        if not o["methods"]:
            return "Tick at least one method"
        return None

    # ---------------------------------------------------------------- run
    def queue(self) -> None:
        """Start the batch in a child process (a click on Queue batch)."""
        if self.busy:
            return
        why = self.problem()
        if why:
            self.summary.setText(why)
            return
        if not self._may_replace():
            return
        self.table_state = BatchTable()
        self.outcome, self.dashboard, self._buffer = None, None, ""
        self.table.setRowCount(0)
        self.bar.setValue(0)
        proc = python_child(self, self._read, self._ended)
        self.process = proc
        self._enable(False)
        self.summary.setText("Planning the jobs and starting a local Dask cluster...")
        proc.start(sys.executable, command(self.project.root, self.options()))

    def _may_replace(self) -> bool:
        """Videos the batch would replace that no batch made (exported by hand under the same
        name): replaced only if the user says so, as the Export dialog asks."""
        o = self.options()
        try:
            jobs = plan_jobs(self.project, clips=o["clips"], onto=o["onto"], methods=o["methods"], layout=o["layout"])
        except AamError:
            return True  # the batch itself says what is wrong with the plan
        mine = unrecorded_outputs(self.project.root, jobs)
        if not mine:
            return True
        names = "\n".join(f"  {p.name}" for p in mine[:8]) + ("\n  ..." if len(mine) > 8 else "")
        n = len(mine)
        if ask(self, f"{n} of the batch's videos exist already and were not made by a batch:\n{names}\n\n"
               "Replace them?", yes="Replace them", no="Cancel", title="Replace videos?"):
            return True
        self.summary.setText("Not queued: it would replace videos exported by hand")
        return False

    def cancel(self) -> None:
        """Stop the batch: running jobs stop at their next frame, queued ones never start."""
        if self.process is None:
            return
        self.process.write(b"cancel\n")
        self.cancel_button.setEnabled(False)
        self.summary.setText("Cancelling: the running jobs stop at their next frame...")

    def shutdown(self, timeout_ms: int = SHUTDOWN_MS) -> None:
        """Cancel a running batch and wait for it to clean up (the window is closing)."""
        proc = self.process
        if proc is None:
            return
        proc.write(b"cancel\n")
        proc.closeWriteChannel()
        if not proc.waitForFinished(timeout_ms):
            proc.kill()  # its Dask workers end with it; Project.open sweeps what it left
            proc.waitForFinished(2000)

    def _enable(self, on: bool) -> None:
        for w in (self.queue_button, self.clips_unseen, self.clips_all, self.clips_chosen, self.onto_list,
                  self.method_list, self.layout_target, self.layout_side, self.workers):
            w.setEnabled(on)
        self.clip_list.setEnabled(on and self.clips_chosen.isChecked())
        self.cancel_button.setEnabled(not on)

    def _read(self, proc) -> None:
        if proc is not self.process:
            return
        events, self._buffer = read_events(proc, self._buffer, parse_line)
        for kind, value in events:
            if kind == "job":
                self._show_row(self.table_state.update(value))
                self._show_summary()
            elif kind == "log" and value.startswith("Dask dashboard:"):
                self.dashboard = value.partition(":")[2].strip()
                self._show_summary()
            elif kind == "result":
                self.outcome = value
            elif kind in ("cancelled", "error"):
                self.outcome = {kind: value}

    def _ended(self, proc, code) -> None:
        if proc is not self.process:
            return
        self._read(proc)
        self.process = None
        self._enable(True)
        outcome = self.outcome
        if outcome is None:  # died without a word: its stderr says why
            err = bytes(proc.readAllStandardError().data()).decode("utf-8", "replace").strip()
            outcome = self.outcome = {"error": (err.splitlines() or [f"exit code {code}"])[-1]}
        if "error" in outcome and not self.table_state.rows:
            self.summary.setText(f"<span style='color:#ff3b30'>Not queued: {outcome['error']}</span>")
        else:
            self.load_results()
            head = "Cancelled" if "cancelled" in outcome else ("Failed" if "error" in outcome else "Finished")
            secs = f" in {outcome['seconds']:.0f} s" if "seconds" in outcome else ""
            self.summary.setText(f"<b>{head}</b>: {self.table_state.summary()}{secs}. "
                                 f"<span style='color:#8e8e93'>Results: {self.results_path()}</span>")
        self.bar.setValue(1000)
        self.finished.emit(outcome)

    # ---------------------------------------------------------------- the table
    def results_path(self) -> Path:
        return Path(self.project.root) / "exports" / "batch.json"

    def load_results(self) -> None:
        """Show ``exports/batch.json`` (the table of the batch that just ended)."""
        try:
            table = json.loads(self.results_path().read_text())["jobs"]
        except (OSError, ValueError, KeyError):
            return  # none written (the plan failed): keep what the events showed
        self.table_state.load(table)
        self.table.setRowCount(0)
        for row in self.table_state.rows.values():
            self._show_row(row)

    def row_of(self, job: str) -> int:
        for r in range(self.table.rowCount()):
            if self.table.item(r, 0).text() == job:
                return r
        return -1

    def _show_row(self, s) -> None:
        r = self.row_of(s.job)
        if r < 0:
            r = self.table.rowCount()
            self.table.insertRow(r)
        frames = "" if s.frames is None else str(s.frames)
        if s.status == "running" and s.total:
            frames = f"{s.done} / {s.total}"
        values = (s.job, s.clip, s.onto, s.method, s.layout, s.status_text(), frames,
                  "" if s.seconds is None else f"{s.seconds:.1f}")
        for c, v in enumerate(values):
            it = self.table.item(r, c)
            if it is None:
                it = QTableWidgetItem()
                self.table.setItem(r, c, it)
            it.setText(v)
        status = self.table.item(r, COLUMNS.index("Status"))
        status.setForeground(QColor(STATUS_COLOURS.get(s.status, "#8e8e93")))
        status.setToolTip(s.error or s.output)

    def _show_summary(self) -> None:
        self.bar.setValue(int(1000 * self.table_state.fraction()))
        dash = f" &nbsp; <a href='{self.dashboard}'>Dask dashboard</a>" if self.dashboard else ""
        self.summary.setText(f"Running: {self.table_state.summary()}{dash}")
        self.summary.setOpenExternalLinks(True)

    def statuses(self) -> dict:
        """``{job: status}`` as the table shows it."""
        return {j: s.status for j, s in self.table_state.rows.items()}


class BatchDialog(QDialog):
    """The batch queue in a window of its own (not modal: editing goes on meanwhile)."""

    def __init__(self, project, parent=None, **initial):
        super().__init__(parent)
        self.setWindowTitle("Batch export")
        self.setModal(False)
        self.resize(900, 640)
        lay = QVBoxLayout(self)
        self.panel = BatchPanel(project, self, **initial)
        lay.addWidget(self.panel)
        row = QHBoxLayout()
        row.addStretch(1)
        self.close_button = QPushButton("Close")
        self.close_button.setToolTip("The batch goes on in the background; reopen it from Export")
        self.close_button.clicked.connect(self.hide)
        row.addWidget(self.close_button)
        lay.addLayout(row)

    def done(self, r) -> None:  # Esc: hide, never end a running batch by accident
        self.hide()


def show_batch_dialog(project, parent, **initial) -> BatchDialog:
    """The batch window of ``parent`` for ``project`` (the one already open, else a new one), shown."""
    for dlg in parent.findChildren(BatchDialog) if parent is not None else []:
        if Path(dlg.panel.project.root) == Path(project.root):
            if not dlg.panel.busy:
                dlg.setParent(None)
                dlg.deleteLater()
                break
            dlg.show()
            dlg.raise_()
            return dlg
    dlg = BatchDialog(project, parent, **initial)
    dlg.show()
    return dlg
