"""Step: each subject's reference frame (METHOD.md §4.1), side by side.

Both subjects' reference frames are shown next to each other with their six
named distances and their Expression Images.  The suggestion
(``pipeline.suggest_reference``: widest inner-lip opening) is preselected; the
user can browse every frame of a subject (clip and frame slider) and press
"Use this frame" (``Project.set_reference_frame``).

The steps after this one need landmarks on every frame of the training clips,
so the top bar also builds the two models and tracks the clips
(``pipeline.build_subject`` / ``pipeline.track_subject``) when they are missing.
"""

from __future__ import annotations

import numpy as np
from PySide6.QtCore import QSize, Qt
from PySide6.QtWidgets import (
    QAbstractItemView,
    QComboBox,
    QFrame,
    QGridLayout,
    QHBoxLayout,
    QHeaderView,
    QLabel,
    QPushButton,
    QSizePolicy,
    QSpinBox,
    QTableWidget,
    QTableWidgetItem,
    QVBoxLayout,
)

from aamcore.correspondence.expression import DISTANCE_NAMES
from aamcore.errors import AamError
from aamcore.steps.correspondence import expression_data, suggest_reference
from curator_gui.errors import error_text, show_error
from curator_gui.model.readiness import BUILD, build_blocker, landmarks_blocker, lost_note
from curator_gui.steps.base import StepWidget, reset_job, warning_label
from curator_gui.widgets.needs import BUILD_HELP, NeedsLabel
from curator_gui.widgets.tools import (
    MUTED,
    TITLE,
    Background,
    FrameSlider,
    ImageView,
    JobBar,
    ei_view,
    face_crop,
    frame_id_text,
    to_qimage,
)

#: Side of the face crop the Reference step draws (the panel scales it to fit).
FACE_SIZE = 400


#: The table's names of the six distances: short enough for its column at 1024x700
#: ("inner mouth opening" was cut to "inner mouth ..."); the full name is the tooltip
#: (eyes: the lids' opening; brows: brow to eye centre).
SHORT_DISTANCE = {"right_eye_opening": "right eye", "left_eye_opening": "left eye",
                  "right_brow_to_eye": "right brow", "left_brow_to_eye": "left brow",
                  "inner_mouth_opening": "mouth opening"}


def distance_labels() -> list:
    """Readable names of the six distances (from ``aamcore.correspondence.expression.DISTANCE_NAMES``)."""
    return [n.replace("_", " ") for n in DISTANCE_NAMES]


class SubjectPanel(QFrame):
    """One subject: its frame, frame chooser, distances and EI."""

    def __init__(self, step: ReferenceStep, role: str):
        super().__init__()
        self.step = step
        self.role = role
        self.subject = None
        self.data = None  # pipeline.ExpressionData
        self.index_of: dict = {}  # (clip, index) -> row of data
        self.suggestion = None
        self.shown = None  # (clip, index) on screen
        self.setObjectName("refPanel")
        self.setStyleSheet("#refPanel { border: 1px solid #3a3a3e; border-radius: 6px; }")
        lay = QVBoxLayout(self)
        lay.setContentsMargins(10, 8, 10, 10)
        head = QHBoxLayout()
        self.title = QLabel(role)
        self.title.setStyleSheet(TITLE)
        self.badge = QLabel()
        head.addWidget(self.title)
        head.addStretch(1)
        head.addWidget(self.badge)
        lay.addLayout(head)
        self.image = ImageView("No frame", QSize(220, 120))
        lay.addWidget(self.image, 1)

        chooser = QHBoxLayout()
        self.clip_box = QComboBox()
        self.clip_box.setMinimumWidth(80)
        self.slider = FrameSlider()
        self.spin = QSpinBox()
        self.spin.setMinimumWidth(60)
        chooser.addWidget(QLabel("Clip"))
        chooser.addWidget(self.clip_box)
        chooser.addWidget(QLabel("Frame"))
        chooser.addWidget(self.slider, 1)
        chooser.addWidget(self.spin)
        lay.addLayout(chooser)

        self.frame_label = QLabel()
        self.frame_label.setStyleSheet("font-size: 13px;")
        # Wraps if need be: on one line, "lgbs8p:34 - reference, suggested (widest mouth
        # opening, eyes open)" made each panel 481 px wide and the step scrolled sideways at
        # 1024 px; the caption is short now and the reason is in its tooltip.
        self.frame_label.setWordWrap(True)
        lay.addWidget(self.frame_label)

        buttons = QHBoxLayout()
        self.use_button = QPushButton("Use this frame")
        self.use_button.setMinimumWidth(10)
        self.use_button.setToolTip("Make the frame shown this subject's reference frame (saved in the project)")
        self.suggest_button = QPushButton("Suggestion")
        self.reference_button = QPushButton("Reference")
        self.reference_button.setToolTip("Show this subject's reference frame")
        self.use_button.clicked.connect(self.use_shown)
        self.suggest_button.clicked.connect(lambda: self.show_frame(self.suggestion))
        self.reference_button.clicked.connect(lambda: self.show_frame(self.reference()))
        buttons.addWidget(self.use_button)
        buttons.addWidget(self.suggest_button)
        buttons.addWidget(self.reference_button)
        buttons.addStretch(1)
        lay.addLayout(buttons)

        bottom = QHBoxLayout()
        eib = QVBoxLayout()
        self.ei = ei_view(112)
        cap = QLabel("Expression Image")
        cap.setStyleSheet(MUTED + "font-size: 11px;")
        cap.setAlignment(Qt.AlignmentFlag.AlignCenter)
        eib.addWidget(self.ei)
        eib.addWidget(cap)
        eib.addStretch(1)
        bottom.addLayout(eib)
        self.table = QTableWidget(6, 3)
        # Short numeric headers: in two panels side by side at 1024 px the long ones left the
        # distance names a few letters ("right...", "mou..."); the full names are tooltips.
        self.table.setHorizontalHeaderLabels(["distance", "frame", "÷ ref."])
        self.table.horizontalHeaderItem(1).setToolTip("this frame's distance (eye-corner units)")
        self.table.horizontalHeaderItem(2).setToolTip("this frame's distance divided by the reference frame's (Eq. 8)")
        self.table.verticalHeader().hide()
        self.table.setEditTriggers(QAbstractItemView.EditTrigger.NoEditTriggers)
        self.table.setSelectionMode(QAbstractItemView.SelectionMode.NoSelection)
        self.table.setFocusPolicy(Qt.FocusPolicy.NoFocus)
        hh = self.table.horizontalHeader()
        hh.setSectionResizeMode(0, QHeaderView.ResizeMode.Stretch)
        hh.setSectionResizeMode(1, QHeaderView.ResizeMode.ResizeToContents)
        hh.setSectionResizeMode(2, QHeaderView.ResizeMode.ResizeToContents)
        self.table.verticalHeader().setDefaultSectionSize(22)
        self.table.setFixedHeight(22 * 6 + self.table.horizontalHeader().sizeHint().height() + 4)
        for r, (key, name) in enumerate(zip(DISTANCE_NAMES, distance_labels(), strict=True)):
            item = QTableWidgetItem(SHORT_DISTANCE.get(key, name))
            item.setToolTip(f"d{r + 1}: {name}")
            self.table.setItem(r, 0, item)
        bottom.addWidget(self.table, 1)
        lay.addLayout(bottom)

        self.clip_box.currentTextChanged.connect(self._clip_chosen)
        self.slider.valueChanged.connect(self._index_chosen)
        self.spin.valueChanged.connect(self.slider.setValue)
        self._busy_ui = False
        self._raw = None  # (frame id, decoded frame) on screen
        self.set_enabled(False)

    # ---------------------------------------------------------------- state
    def project(self):
        return self.step.project

    def reference(self):
        return self.project().reference_frame(self.subject) if self.subject else None

    def set_enabled(self, on: bool) -> None:
        for w in (self.clip_box, self.slider, self.spin, self.use_button, self.suggest_button, self.reference_button):
            w.setEnabled(on)

    def set_subject(self, subject) -> None:
        self.subject = subject
        self.data = None
        self.index_of = {}
        self.suggestion = None
        self.shown = None
        self._raw = None
        self.image.set_image(None)
        self.ei.set_image(None)
        self.badge.clear()
        self.frame_label.clear()
        for r in range(6):
            for c in (1, 2):
                self.table.setItem(r, c, QTableWidgetItem(""))
        self._busy_ui = True
        self.clip_box.clear()
        if subject is not None:
            role = self.project().subject(subject).role
            self.title.setText(f"{subject}  ({role})")
            self.clip_box.addItems(self.project().clip_names(subject))
        else:
            self.title.setText(self.role)
        self._busy_ui = False
        self.set_enabled(subject is not None)

    def set_data(self, data) -> None:
        """The subject's ``ExpressionData`` (distances and EIs of every frame with landmarks)."""
        self.data = data
        self.index_of = {(str(c), int(i)): k for k, (c, i) in enumerate(data.frame_ids)} if data is not None else {}
        if self._raw is not None:
            self.set_frame_image(*self._raw)  # the landmarks came after the frame: draw them now
        self.refresh()

    def set_suggestion(self, fid) -> None:
        self.suggestion = (str(fid[0]), int(fid[1])) if fid is not None else None
        if self.shown is None:
            self.show_frame(self.reference() or self.suggestion)
        self.refresh()

    # ---------------------------------------------------------------- browsing
    def show_frame(self, fid) -> None:
        if fid is None or self.subject is None:
            return
        clip, index = str(fid[0]), int(fid[1])
        self._busy_ui = True
        self.clip_box.setCurrentText(clip)
        n = self.project().clip(self.subject, clip).n_frames
        self.slider.setRange(0, n - 1)
        self.spin.setRange(0, n - 1)
        self.slider.setValue(index)
        self.spin.setValue(index)
        self._busy_ui = False
        self.shown = (clip, index)
        self.step.load_frame(self, self.shown)
        self.refresh()

    def _clip_chosen(self, clip: str) -> None:
        if self._busy_ui or not clip:
            return
        self.show_frame((clip, min(self.slider.value(), self.project().clip(self.subject, clip).n_frames - 1)))

    def _index_chosen(self, i: int) -> None:
        if self._busy_ui or self.shown is None:
            return
        self.spin.blockSignals(True)
        self.spin.setValue(i)
        self.spin.blockSignals(False)
        self.show_frame((self.shown[0], i))

    def set_frame_image(self, fid, image) -> None:
        if fid != self.shown:
            return
        self._raw = (fid, image)
        k = self.index_of.get(fid)
        if self.data is not None and k is not None:
            # The face, as the Correspondences step and the paper's Fig. 3 show it, with its
            # landmarks and contours: on a whole HD frame the expression and the fit were
            # too small to judge (dots under a pixel).
            q = face_crop(image, self.data.points[k], FACE_SIZE, draw=True)
        else:
            q = to_qimage(image)
        self.image.set_image(q)

    def use_shown(self) -> None:
        if self.shown is None:
            return
        try:
            self.project().set_reference_frame(self.subject, self.shown)
        except AamError as e:
            show_error(self.window(), e)
            return
        self.step.reference_changed(self)

    # ---------------------------------------------------------------- display
    def refresh(self) -> None:
        ref, sug, fid = self.reference(), self.suggestion, self.shown
        tags = []
        if fid is not None and fid == ref:
            tags.append("reference")
        if fid is not None and fid == sug:
            tags.append("suggested")
        self.frame_label.setText(f"{frame_id_text(fid)}" + (f"  -  {', '.join(tags)}" if tags else ""))
        # Why it is suggested goes in the tooltip: a second line made the step scroll at 1024x700.
        self.frame_label.setToolTip("Suggested: the widest inner-mouth opening among the frames with the eyes "
                                    "open at least as wide as usual" if fid is not None and fid == sug else "")
        if ref is None:
            self.badge.setText("no reference yet")
            self.badge.setStyleSheet("color: #ff9f0a; font-weight: 600;")
        else:
            self.badge.setText(f"reference {frame_id_text(ref)}")
            self.badge.setStyleSheet("color: #34c759; font-weight: 600;")
        # The frame id goes in the tooltip: a growing label would widen the step (issue 14 layout).
        self.suggest_button.setToolTip(f"Show the suggested frame {frame_id_text(sug)}" if sug else "No suggestion")
        self.suggest_button.setEnabled(sug is not None and fid != sug)
        self.reference_button.setEnabled(ref is not None and fid != ref)
        k = self.index_of.get(fid) if fid is not None else None
        has = self.data is not None and k is not None and np.isfinite(self.data.distances[k]).all()
        self.use_button.setEnabled(bool(has) and fid != ref)
        self.use_button.setToolTip("" if has or fid is None else "This frame has no landmarks (track the clip first)")
        if not has:
            self.ei.set_image(None)
            for r in range(6):
                self.table.item(r, 1).setText("-") if self.table.item(r, 1) else None
                self.table.item(r, 2).setText("-") if self.table.item(r, 2) else None
            if fid is not None and self.data is not None:
                self.frame_label.setText(self.frame_label.text() + "  -  no landmarks on this frame")
            return
        d = self.data.distances[k]
        kr = self.index_of.get(ref) if ref is not None else None
        dr = self.data.distances[kr] if kr is not None else None
        for r in range(6):
            self.table.item(r, 1).setText(f"{d[r]:.3f}")
            self.table.item(r, 1).setTextAlignment(Qt.AlignmentFlag.AlignRight | Qt.AlignmentFlag.AlignVCenter)
            ratio = f"{d[r] / dr[r]:.2f}" if dr is not None and dr[r] > 0 else "-"
            self.table.item(r, 2).setText(ratio)
            self.table.item(r, 2).setTextAlignment(Qt.AlignmentFlag.AlignRight | Qt.AlignmentFlag.AlignVCenter)
        self.ei.set_image(self.data.images[k])


class ReferenceStep(StepWidget):
    """Choose the reference frame of each subject (suggestion preselected)."""

    key = "reference"
    title = "Reference"
    summary = "Pick one frame per subject showing the same expression (open mouth); the tool suggests one."
    uses_frame_strip = False

    def __init__(self, window, parent=None):
        super().__init__(window, parent)
        self.project = None
        self.bg = Background(self)
        lay = QVBoxLayout(self)
        lay.setContentsMargins(12, 10, 12, 10)
        top = QHBoxLayout()
        t = QLabel("Reference frames")
        t.setStyleSheet("font-size: 18px; font-weight: 600;")
        top.addWidget(t)
        top.addSpacing(16)
        self.status = QLabel()
        self.status.setStyleSheet(MUTED)
        self.status.setWordWrap(True)
        self.status.setSizePolicy(QSizePolicy.Policy.Ignored, QSizePolicy.Policy.Preferred)
        top.addWidget(self.status, 1)
        self.prepare_button = QPushButton(BUILD)
        self.prepare_button.setToolTip(BUILD_HELP)
        self.prepare_button.clicked.connect(self.prepare)
        top.addWidget(self.prepare_button)
        lay.addLayout(top)
        help_ = QLabel("Choose a frame of each subject showing the same expression - the paper uses an open mouth. "
                       "The six distances of every other frame are divided by the reference's (Eq. 8).")
        help_.setWordWrap(True)
        help_.setStyleSheet(MUTED)
        lay.addWidget(help_)
        self.job = JobBar()
        lay.addWidget(self.job)
        self.needs = NeedsLabel()
        lay.addWidget(self.needs)
        self.missing = warning_label()
        lay.addWidget(self.missing)
        grid = QGridLayout()
        grid.setHorizontalSpacing(12)
        self.panels = [SubjectPanel(self, "source"), SubjectPanel(self, "target")]
        for c, p in enumerate(self.panels):
            grid.addWidget(p, 0, c)
            grid.setColumnStretch(c, 1)
        lay.addLayout(grid, 1)
        self._loaded = False

    # ---------------------------------------------------------------- hooks
    def project_changed(self, project, session) -> None:
        self.bg.forget()
        reset_job(self.job)
        self.project = project
        self.missing.clear()
        self.missing.hide()
        self._loaded = False
        names = (project.source, project.target) if project else (None, None)
        for p, name in zip(self.panels, names, strict=True):
            p.set_subject(name)
        self.update_status()
        if project is not None and self.window.current_step() is self:
            self.load()

    def activated(self) -> None:
        if self.project is not None and not self._loaded:
            self.load()

    # ---------------------------------------------------------------- loading
    def update_status(self) -> None:
        """The top line and the build button, from the window's project status."""
        self.status_changed(self.window.status if self.project is not None else None)

    def status_changed(self, status) -> None:
        pr = self.project
        if pr is None or status is None:
            self.status.clear()
            self.needs.show_needs(None)
            return
        parts = []
        for s in status.subjects:
            model = "model" if s.model else "no model"
            lost = f", {s.lost} lost frames" if s.lost else ""
            parts.append(f"{s.name}: {model}, {s.tracked}/{len(s.clips)} tracked{lost}")
        self.status.setText("  |  ".join(parts))  # one line beside the title at 1024x700 (it wrapped)
        ready = all(s.model and not s.model_stale and s.all_tracked for s in status.subjects)
        self.prepare_button.setText("Rebuild and retrack" if ready else BUILD)
        why = build_blocker(status)
        running = self.window.build_worker is not None
        self.prepare_button.setEnabled(why is None and not running)
        self.prepare_button.setToolTip(why or ("Building and tracking..." if running else BUILD_HELP))
        lost = [lost_note(status, s.name, c.clip) for s in status.subjects for c in s.clips]
        lost = [t for t in lost if t]
        more = f" (and {len(lost) - 2} more clips)" if len(lost) > 2 else ""
        self.needs.show_needs(landmarks_blocker(status) or ("; ".join(lost[:2]) + more if lost else None))
        if ready and not self._loaded_ready and self._loaded:
            self._loaded_ready = True
            self.load()  # landmarks on every frame now: distances and EIs of them all
        self._loaded_ready = ready

    _loaded_ready = False

    def load(self) -> None:
        """Distances, EIs and suggestions of both subjects, off the UI thread."""
        self._loaded = True
        miss = ""
        self.missing.setText(miss)
        self.missing.setVisible(bool(miss))
        for p in self.panels:
            if p.subject is None:
                continue
            self._load_panel(p)

    def _load_panel(self, panel: SubjectPanel) -> None:
        pr, s = self.project, panel.subject
        ed, sr = expression_data, suggest_reference
        if sr is not None:
            self.bg.call(("suggest", s), sr, pr, s, on_result=panel.set_suggestion,
                         on_error=lambda e, p=panel: self._no_suggestion(p, e))
        elif panel.shown is None:
            panel.show_frame(pr.reference_frame(s) or (pr.clip_names(s)[0], 0))
        if ed is not None:
            self.bg.call(("data", s), ed, pr, s, on_result=panel.set_data,
                         on_error=lambda e, p=panel: self._no_data(p, e))

    def _no_suggestion(self, panel, error) -> None:
        panel.set_suggestion(None)
        if panel.shown is None:
            first = (self.project.clip_names(panel.subject)[0], 0)
            panel.show_frame(self.project.reference_frame(panel.subject) or first)
        self._note(f"{panel.subject}: {error_text(error)}")

    def _no_data(self, panel, error) -> None:
        panel.set_data(None)
        self._note(f"{panel.subject}: {error_text(error)}")

    def _note(self, text: str) -> None:
        self.missing.setText(text)
        self.missing.setVisible(True)

    def load_frame(self, panel: SubjectPanel, fid) -> None:
        key = (panel.subject, fid[0], fid[1])
        frame = self.window.frames.peek(key) if self.window.frames is not None else None
        if frame is not None:
            panel.set_frame_image(fid, frame)
            return
        frames = self.window.frames
        self.bg.call(("frame", panel.role), frames.get, key,
                     on_result=lambda img, p=panel, f=fid: p.set_frame_image(f, img))

    def reference_changed(self, panel: SubjectPanel) -> None:
        """A reference was chosen: every d̄ and EI of that subject changes; reload them."""
        self.window.statusBar().showMessage(
            f"Reference frame of {panel.subject}: {frame_id_text(panel.reference())} (saved)", 5000)
        panel.refresh()
        ed = expression_data
        if ed is not None:
            self.bg.call(("data", panel.subject), ed, self.project, panel.subject, on_result=panel.set_data,
                         on_error=lambda e, p=panel: self._no_data(p, e))

    # ---------------------------------------------------------------- build and track
    def prepare(self) -> None:
        """The window's "Build models and track clips" (progress in the status bar)."""
        self.window.build_and_track()
