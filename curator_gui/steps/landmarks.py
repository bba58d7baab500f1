"""Step 1: landmarks. The editor view on the current frame, with a line saying what is shown,
and the model in the loop (issue 16): suggested frames, predict-then-correct, a background
rebuild and re-track after every few annotations, and "Next frame to check"."""

from __future__ import annotations

import sys

from PySide6.QtCore import QObject, QSize, Qt, QTimer, Signal
from PySide6.QtWidgets import (
    QCheckBox,
    QHBoxLayout,
    QLabel,
    QListWidget,
    QListWidgetItem,
    QMessageBox,
    QPushButton,
    QVBoxLayout,
    QWidget,
)

from aamcore.errors import AamError
from aamcore.project.store import load_track
from aamcore.steps.landmarks import review_frames, suggest_frames
from curator_gui import keymap
from curator_gui.model.rebuild import parse_line
from curator_gui.model.session import ANNOTATION, SUGGESTION, TRACKED
from curator_gui.model.store import FrameKey
from curator_gui.settings import set_suggested_frames, suggested_frames
from curator_gui.steps.base import StepWidget
from curator_gui.widgets.editor_view import LandmarkView
from curator_gui.widgets.elided_label import ElidedLabel
from curator_gui.widgets.help_overlay import HelpOverlay
from curator_gui.workers import Worker, python_child, read_events, start

_PILLS = {
    ANNOTATION: ("ANNOTATED", "#34c759", "#0b2e15"),
    TRACKED: ("TRACKED", "#0a84ff", "#ffffff"),
    SUGGESTION: ("SUGGESTION", "#ff9f0a", "#2e1a00"),
    "none": ("NO LANDMARKS", "#636366", "#ffffff"),
}


#: The model rebuilds after this many new annotations (and once a subject first has enough).
REBUILD_EVERY = 3
#: A model needs at least this many annotated frames (``docs/FITTING.md``).
MIN_FRAMES = 5
#: Quiet time after an edit before a rebuild starts (a run of drags is one burst of work).
REBUILD_DELAY_MS = 600
#: Frames "Suggest frames" proposes.
SUGGEST_N = 8


def suggest_frames_job(project, subject, n, progress=None) -> list:
    """:func:`aamcore.steps.landmarks.suggest_frames` (run on a pool thread)."""
    return suggest_frames(project, subject, n, progress=progress)


class _ShortList(QListWidget):
    """The suggested frames: as tall as the panel leaves, asking for little.

    The step sits in a scroll area that gives it its preferred height; a list's default
    hint (192 px) made that taller than a 1280x800 window's room, and "Next frame to
    check" went below the fold."""

    def sizeHint(self):
        return QSize(200, 80)


class ModelLoop(QObject):
    """Rebuilds and re-tracks a subject in a child process after every few new annotations.

    The next edit cancels a run in progress (its work would be stale) and, once the edits
    pause for :data:`REBUILD_DELAY_MS`, a new run starts while enough new annotations are
    pending.

    Signals
    -------
    status(str)
        A line for the panel.
    rebuilt(dict)
        A run finished (``curator_gui.model.rebuild.rebuild_and_track``'s result).
    """

    status = Signal(str)
    rebuilt = Signal(dict)

    def __init__(self, window, parent=None):
        super().__init__(parent)
        self.window = window
        self.every = REBUILD_EVERY
        self.pending: dict = {}  # subject -> new annotations since the last finished run
        self.worker = None
        self.subject = None
        self.runs = 0
        self.cancelled = 0
        self._task = None
        self.timer = QTimer(self)
        self.timer.setSingleShot(True)
        self.timer.setInterval(REBUILD_DELAY_MS)
        self.timer.timeout.connect(self.start)

    @property
    def running(self) -> bool:
        return self.worker is not None

    def reset(self) -> None:
        self.cancel()
        self.timer.stop()
        self.pending = {}
        self.subject = None

    def edited(self, key) -> None:
        """An annotation was made or changed (the session's ``annotated`` event)."""
        self.added(key.subject, 1)

    def added(self, subject: str, n: int) -> None:
        """``n`` annotations of ``subject`` were made or changed: an edit, an import, or
        frames another program annotated (each counts as one edit)."""
        project = self.window.project
        if project is None or n <= 0:
            return
        if self.cancel():
            self.status.emit("Rebuild cancelled by the edit; it starts again when you pause")
        self.pending[subject] = self.pending.get(subject, 0) + n
        total = self.window.session.store.annotated_count(subject)
        has_model = project.model_path(subject).exists()
        if total >= MIN_FRAMES and (self.pending[subject] >= self.every or not has_model):
            self.subject = subject
            self.timer.start()
        elif total < MIN_FRAMES:
            self.count(subject)
        else:
            left = self.every - self.pending[subject]
            self.status.emit(f"Model rebuilds after {left} more annotation{'s' if left > 1 else ''}")

    def count(self, subject: str) -> None:
        """Say how many annotated frames ``subject`` has while it has too few for a model."""
        project = self.window.project
        if project is None or self.running:
            return
        n = self.window.session.store.annotated_count(subject)
        if n < MIN_FRAMES:
            self.status.emit(f"{n} annotated frame{'' if n == 1 else 's'} of {subject}; "
                             f"a model needs at least {MIN_FRAMES}")

    def cancel(self) -> bool:
        """Cancel a run in progress (kill the child process); True if there was one."""
        proc = self.worker
        if proc is None:
            return False
        self._finish(proc)
        proc.kill()
        proc.waitForFinished(1000)  # a killed process ends at once; reap it
        # What it wrote before it was stopped is the editor's own, not another program's.
        self.window.watcher.mark_own()
        self.cancelled += 1
        return True

    def start(self) -> None:
        """Start a run for ``self.subject`` now (the timer calls it): a child process
        (:mod:`curator_gui.model.rebuild`), so that it never holds the editor's
        interpreter lock."""
        project = self.window.project
        if project is None or self.subject is None or self.worker is not None:
            return
        proc = python_child(self, self._read, self._ended)
        self.worker = proc
        self._buffer = ""
        self._result = None
        self._error = None
        self._task = self.window.activity.begin(f"Rebuilding {self.subject}'s model and re-tracking")
        self.status.emit(f"Rebuilding {self.subject}'s model and re-tracking its clips...")
        proc.start(sys.executable, ["-m", "curator_gui.model.rebuild", str(project.root), self.subject])

    def _read(self, proc) -> None:
        if proc is not self.worker:
            return
        events, self._buffer = read_events(proc, self._buffer, parse_line)
        for kind, value in events:
            if kind == "progress" and self._task is not None:
                self.window.activity.progress(self._task, *value)
            elif kind == "result":
                self._result = value
            elif kind == "error":
                self._error = value

    def _finish(self, proc) -> None:
        if proc is self.worker:
            self.worker = None
            if self._task is not None:
                self.window.activity.end(self._task)
                self._task = None

    def _ended(self, proc, code) -> None:
        if proc is not self.worker:
            return  # cancelled: its work is stale
        self._read(proc)
        self._finish(proc)
        if self._result is None:
            err = self._error or bytes(proc.readAllStandardError().data()).decode("utf-8", "replace").strip()
            self.status.emit(f"Rebuild failed: {(err.splitlines() or ['exit code ' + str(code)])[-1]}")
            return
        result = self._result
        self.runs += 1
        self.pending[result["subject"]] = 0
        self.status.emit(f"Model of {result['subject']} rebuilt from {result['annotated']} frames; "
                         f"{result['lost']} of {result['frames']} frames lost ({result['seconds']:.0f} s)")
        self.rebuilt.emit(result)


class LandmarksStep(StepWidget):
    """Annotate frames: drag points, box-select, suggest, accept, copy, undo."""

    key = "landmarks"
    title = "Landmarks"
    summary = "Place the 68 iBUG points on the training frames of each subject."
    uses_editor_keys = True

    def __init__(self, window, parent=None):
        super().__init__(window, parent)
        self._seen: dict = {}  # subject -> annotated frames as last seen (status_changed)
        lay = QVBoxLayout(self)
        lay.setContentsMargins(0, 0, 0, 0)
        lay.setSpacing(0)
        bar = QWidget()
        bar.setObjectName("infoBar")
        bar.setStyleSheet("#infoBar { background: #1c1c1e; } QLabel { color: #e5e5ea; font-size: 13px; }")
        row = QHBoxLayout(bar)
        row.setContentsMargins(12, 7, 12, 7)
        row.setSpacing(12)
        self.frame_label = QLabel("No project")
        self.frame_label.setStyleSheet("font-weight: 600; font-size: 14px;")
        self.pill = QLabel()
        # Long hints must not set the window's minimum width: on a small window the hint
        # ends in "..." (its tooltip holds it whole) rather than being cut mid-word.
        self.state_label = ElidedLabel()
        self.state_label.setStyleSheet("color: #aeaeb2;")
        row.addWidget(self.frame_label)
        row.addWidget(self.pill)
        row.addWidget(self.state_label, 1)
        # The Fig. 1 colour key, so the colours explain themselves.
        legend = QLabel(
            '<span style="color:#ff3b30">&#9679;</span> upper &nbsp; '
            '<span style="color:#34c759">&#9679;</span> lower &nbsp; '
            '<span style="color:#0a84ff">&#9679;</span> shared'
        )
        legend.setStyleSheet("color: #aeaeb2; font-size: 12px;")
        legend.setToolTip("Point colours as in the paper's Fig. 1: upper face, lower face, shared (31, 33, 35)")
        row.addWidget(legend)
        lay.addWidget(bar)
        body = QHBoxLayout()
        body.setContentsMargins(0, 0, 0, 0)
        body.setSpacing(0)
        self.container = QWidget()
        self._container_lay = QVBoxLayout(self.container)
        self._container_lay.setContentsMargins(0, 0, 0, 0)
        body.addWidget(self.container, 1)
        body.addWidget(self._build_loop_panel())
        lay.addLayout(body, 1)
        self.view = None
        self.help = HelpOverlay(self.container)
        self.session = None
        self.loop = ModelLoop(window, self)
        self.loop.status.connect(self.loop_label.setText)
        self.loop.rebuilt.connect(self._on_rebuilt)
        self._suggest_worker = None

    # ------------------------------------------------------------------ the loop panel
    def _build_loop_panel(self) -> QWidget:
        panel = QWidget()
        panel.setObjectName("loopPanel")
        panel.setFixedWidth(210)
        panel.setStyleSheet(
            "#loopPanel { background: #232326; } QLabel, QCheckBox { color: #e5e5ea; }"
            "QListWidget { background: #1c1c1e; color: #e5e5ea; border: 1px solid #3a3a3c; }"
            "QListWidget::item:selected { background: #0a84ff; color: white; }"
        )
        v = QVBoxLayout(panel)
        v.setContentsMargins(8, 8, 8, 8)
        v.setSpacing(6)
        head = QLabel("MODEL IN THE LOOP")
        head.setStyleSheet("color: #8e8e93; font-size: 11px; font-weight: 600;")
        v.addWidget(head)
        self.suggest_button = QPushButton("Suggest frames")
        self.suggest_button.setToolTip(f"{SUGGEST_N} diverse frames of this subject to annotate "
                                       "(k-means on face crops); G goes to the next one")
        self.suggest_button.clicked.connect(self.suggest_frames)
        v.addWidget(self.suggest_button)
        self.suggested_list = _ShortList()
        self.suggested_list.setObjectName("suggestedFrames")
        self.suggested_list.setFocusPolicy(Qt.FocusPolicy.NoFocus)
        self.suggested_list.itemClicked.connect(self._suggested_clicked)
        v.addWidget(self.suggested_list, 1)
        self.predict_box = QCheckBox("Predict points on new frames")
        self.predict_box.setToolTip("Moving to a frame with no landmarks shows the best prediction: "
                                    "the model's fit, the nearest annotation carried by optical flow, "
                                    "or a mean face on the detected face")
        self.predict_box.setChecked(True)
        self.predict_box.toggled.connect(self._predict_toggled)
        v.addWidget(self.predict_box)
        self.follow_box = QCheckBox("The rest follows a drag")
        self.follow_box.setToolTip("Correcting a prediction, the points not dragged yet are re-placed from the "
                                   "dragged ones and the subject's shape model after every drag")
        self.follow_box.setChecked(True)
        self.follow_box.toggled.connect(self._follow_toggled)
        v.addWidget(self.follow_box)
        self.check_button = QPushButton("Next frame to check (W)")
        self.check_button.setToolTip("The worst-fitting or lost tracked frame not shown yet in this pass; "
                                     "correct it (or Enter) to make it an annotation")
        self.check_button.clicked.connect(lambda: self.session is not None and keymap.next_to_check(self.session))
        v.addWidget(self.check_button)
        self.loop_label = QLabel("Annotate a few frames: the model rebuilds itself in the background")
        self.loop_label.setWordWrap(True)
        self.loop_label.setStyleSheet("color: #aeaeb2; font-size: 12px;")
        v.addWidget(self.loop_label)
        return panel

    def _follow_toggled(self, on: bool) -> None:
        if self.session is not None:
            self.session.complete_rest = bool(on)

    def _predict_toggled(self, on: bool) -> None:
        if self.session is not None:
            self.session.auto_predict = bool(on)

    def suggest_frames(self):
        """Run ``aamcore.steps.landmarks.suggest_frames`` for the current subject off the UI thread."""
        s = self.session
        if s is None or s.key is None or self._suggest_worker is not None:
            return None
        subject = s.key.subject
        w = Worker(suggest_frames_job, s.project, subject, SUGGEST_N, with_progress=True)
        self._suggest_worker = w
        self.suggest_button.setEnabled(False)

        def got(frames, session=s):
            if session is self.session:
                keys = [FrameKey(subject, f["clip"], f["frame"]) for f in frames]
                set_suggested_frames(self.window.settings, session.project.root, subject,
                                     [(k.clip, k.index) for k in keys])
                if session.key is not None and session.key.subject != subject:
                    self._suggested[subject] = keys  # another subject is shown now: kept for later
                    return
                session.set_suggested(keys)
                self._fill_suggested()
                self.prefetch(session.suggested)

        def finished():
            self._suggest_worker = None
            self.suggest_button.setEnabled(True)

        w.signals.finished.connect(finished)
        return self.window.run_worker(w, f"Suggesting frames of {subject}", on_result=got)

    def prefetch(self, keys) -> None:
        """Decode frames the user will jump to (suggested, worst first) into the shared
        frame cache off the UI thread, so that the jump itself never waits for a decode."""
        cache = self.window.frames
        if cache is None:
            return
        keys = [FrameKey(*k) for k in keys if FrameKey(*k) not in cache]
        if not keys:
            return

        def fetch():
            for k in keys:
                cache.get(k)

        w = Worker(fetch)
        self._prefetching = w  # keep the Python wrapper alive until it runs
        w.signals.error.connect(lambda e: None)  # a bad frame shows its error when it is displayed
        start(w, self.window.pool)

    def _fill_suggested(self) -> None:
        lst = self.suggested_list
        lst.clear()
        s = self.session
        if s is None:
            return
        for k in s.suggested:
            done = s.store.is_annotated(k)
            mark = "\u2713" if done else "\u2022"  # a tick once annotated
            item = QListWidgetItem(f"{mark}  {k.clip}:{k.index}")
            item.setData(Qt.ItemDataRole.UserRole, tuple(k))
            item.setToolTip("annotated" if done else "not annotated yet: click to show it")
            lst.addItem(item)

    def _suggested_clicked(self, item) -> None:
        if self.session is not None:
            self.session.goto(item.data(Qt.ItemDataRole.UserRole))
            if self.view is not None:
                self.view.setFocus(Qt.FocusReason.OtherFocusReason)

    def _confirm(self, question: str, on_yes) -> None:
        """Ask before a suggestion replaces a hand annotation, without blocking the editor."""
        box = QMessageBox(QMessageBox.Icon.Question, "Replace the annotation?", question,
                          QMessageBox.StandardButton.Yes | QMessageBox.StandardButton.No, self)
        box.setDefaultButton(QMessageBox.StandardButton.No)
        box.setObjectName("confirmReplace")
        box.setAttribute(Qt.WidgetAttribute.WA_DeleteOnClose, True)
        box.accepted.connect(on_yes)  # Yes is the accept role
        box.open()
        self.confirm_box = box

    def _on_store_changed(self, key) -> None:
        s = self.session
        if s is None or key.subject not in s.project.subjects:
            return
        if key in s.suggested:
            self._fill_suggested()
        # The store's cached count: this runs for every frame of an import and its undo
        # (listing every clip's annotation folder here cost ~4 ms a frame).
        self._seen[key.subject] = s.store.annotated_count(key.subject)
        self.loop.count(key.subject)

    def status_changed(self, status) -> None:
        """Annotations another program added (``aamcore import-landmarks`` while the window
        is open) count for the model in the loop as the editor's own do, and the panel's
        ticks and count show them."""
        s = self.session
        if s is None:
            return
        grown = False
        for sub in status.subjects:
            seen = self._seen.get(sub.name)
            self._seen[sub.name] = sub.annotated
            if seen is not None and sub.annotated > seen:
                grown = True
                self.loop.added(sub.name, sub.annotated - seen)
        if grown:
            self._fill_suggested()
            if s.key is not None and not self.loop.running and not self.loop.timer.isActive():
                self.loop.count(s.key.subject)

    def _on_annotated(self, key) -> None:
        self.loop.edited(key)

    def _on_rebuilt(self, result) -> None:
        s = self.session
        if s is None:
            return
        s.tracks_changed()
        self.window.refresh_project_state()
        self.update_quality()
        try:
            rows = review_frames(s.project, result["subject"], 8)
        except AamError:
            rows = []
        self.prefetch([(result["subject"], r["clip"], r["frame"]) for r in rows])

    def update_quality(self) -> None:
        """Colour the frame strip of the current clip by its track's fit quality."""
        s = self.session
        strip = getattr(self.window, "strip", None)
        if s is None or s.key is None or strip is None:
            return
        try:
            t = load_track(s.project, s.key.subject, s.key.clip)
        except AamError:
            t = None
        m = strip.strip_model
        if t is None or t.score is None:
            m.set_quality(s.key.subject, s.key.clip, None, None)
        else:
            m.set_quality(s.key.subject, s.key.clip, t.score, t.lost)

    def project_changed(self, project, session) -> None:
        if self.view is not None:
            self.view.detach()
            self.view.setParent(None)
            self.view.deleteLater()
            self.view = None
        self.loop.reset()
        self.session = session
        self._suggested: dict = {}  # subject -> its suggested frames while another is shown
        self._seen: dict = {}  # subject -> annotated frames as last seen (status_changed)
        self._last_key = None
        self.suggested_list.clear()
        if session is not None:  # what Suggest frames proposed in an earlier session
            pr = session.project
            for subject, frames in suggested_frames(self.window.settings, pr.root).items():
                if subject in pr.subjects:
                    clips = set(pr.clip_names(subject))
                    self._suggested[subject] = [FrameKey(subject, c, i) for c, i in frames
                                                if c in clips and i < pr.clip(subject, c).n_frames]
        if session is None:
            self.frame_label.setText("No project")
            self.pill.clear()
            self.state_label.setText("")
            return
        self.view = LandmarkView(session, self.window.frame_for)
        self._container_lay.addWidget(self.view)
        self.view.pointHovered.connect(self.window.show_point_hover)
        session.events.points_changed.connect(lambda live: None if live else self.refresh())
        session.events.frame_changed.connect(lambda key: self.refresh())
        session.events.request.connect(self._on_request)
        session.events.annotated.connect(self._on_annotated)
        session.events.imported.connect(lambda subject, n: self.loop.added(subject, n))
        # Every change, undo and deletion included (``annotated`` is only a new annotation):
        # the suggested list's ticks and the count follow what is on disk.
        session.store.listeners.append(self._on_store_changed)
        session.events.frame_changed.connect(self._on_frame_for_loop)
        session.auto_predict = self.predict_box.isChecked()
        session.complete_rest = self.follow_box.isChecked()
        session.confirm = self._confirm
        self.help.raise_()
        self.refresh()
        self.update_quality()
        if session.key is not None:
            self._restore_suggested(session.key.subject)
            self._last_key = session.key

    def _on_frame_for_loop(self, key) -> None:
        last = getattr(self, "_last_key", None)
        if last is None:
            self._restore_suggested(key[0])
        if last is None or (last[0], last[1]) != (key[0], key[1]):
            self.update_quality()  # another clip: its own track's colours
        if last is not None and last[0] != key[0]:
            self._subject_changed(last[0], key[0])
        self._last_key = key

    def _restore_suggested(self, subject: str) -> None:
        """On the project's first frame: the subject's suggested frames of an earlier session."""
        s = self.session
        if s is not None and not s.suggested and self._suggested.get(subject):
            s.suggested = self._suggested.pop(subject)
            self._fill_suggested()

    def _subject_changed(self, old: str, new: str) -> None:
        """The panel follows the subject shown: its own suggested frames and its own count
        (it kept the other subject's list and "Model rebuilds after 2 more annotations")."""
        s = self.session
        self._suggested[old] = list(s.suggested)
        s.suggested = self._suggested.get(new, [])
        self._fill_suggested()
        self.prefetch(s.suggested)  # as when they were suggested: G never waits for a decode
        if self.loop.running:
            return  # the rebuild's progress line stays
        n = s.store.annotated_count(new)
        frames = f"{n} annotated frames of {new}"
        if n < MIN_FRAMES:
            self.loop.count(new)  # the count the loop says after an edit
        elif s.project.model_path(new).exists():
            self.loop_label.setText(f"{frames}; its model is built")
        else:
            self.loop_label.setText(f"{frames}: its model builds when you pause")

    def _on_request(self, name: str) -> None:
        if name == "help":
            self.help.toggle()

    def refresh(self) -> None:
        s = self.session
        if s is None or s.key is None:
            return
        k = s.key
        n = s.project.clip(k.subject, k.clip).n_frames
        # 0-based like the CLI's CLIP:INDEX frame ids.
        self.frame_label.setText(f"{k.subject} / {k.clip}:{k.index}   (frames 0-{n - 1})")
        text, bg, fg = _PILLS[s.doc.kind]
        if self.pill.text() != text:  # restyling costs more than the rest of a frame switch
            self.pill.setText(text)
            self.pill.setStyleSheet(
                f"background: {bg}; color: {fg}; font-weight: 700; font-size: 11px; "
                "padding: 2px 8px; border-radius: 8px;"
            )
        self.state_label.setText(s.state_text())

    def activated(self) -> None:
        if self.view is not None:
            self.view.setFocus(Qt.FocusReason.OtherFocusReason)
