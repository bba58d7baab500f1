"""Step 1: landmarks. The editor view on the current frame, with a line saying what is shown."""

from __future__ import annotations

from PySide6.QtCore import Qt
from PySide6.QtWidgets import QHBoxLayout, QLabel, QSizePolicy, QVBoxLayout, QWidget

from curator_gui.model.session import ANNOTATION, SUGGESTION, TRACKED
from curator_gui.steps.base import StepWidget
from curator_gui.widgets.editor_view import LandmarkView
from curator_gui.widgets.help_overlay import HelpOverlay

_PILLS = {
    ANNOTATION: ("ANNOTATED", "#34c759", "#0b2e15"),
    TRACKED: ("TRACKED", "#0a84ff", "#ffffff"),
    SUGGESTION: ("SUGGESTION", "#ff9f0a", "#2e1a00"),
    "none": ("NO LANDMARKS", "#636366", "#ffffff"),
}


class LandmarksStep(StepWidget):
    """Annotate frames: drag points, box-select, suggest, accept, copy, undo."""

    key = "landmarks"
    title = "Landmarks"
    summary = "Place the 68 iBUG points on the training frames of each subject."
    uses_editor_keys = True

    def __init__(self, window, parent=None):
        super().__init__(window, parent)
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
        self.state_label = QLabel()
        self.state_label.setStyleSheet("color: #aeaeb2;")
        # Long hints must not set the window's minimum width: let them be cut on small windows.
        self.state_label.setSizePolicy(QSizePolicy.Policy.Ignored, QSizePolicy.Policy.Preferred)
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
        self.container = QWidget()
        self._container_lay = QVBoxLayout(self.container)
        self._container_lay.setContentsMargins(0, 0, 0, 0)
        lay.addWidget(self.container, 1)
        self.view = None
        self.help = HelpOverlay(self.container)
        self.session = None

    def project_changed(self, project, session) -> None:
        if self.view is not None:
            self.view.setParent(None)
            self.view.deleteLater()
            self.view = None
        self.session = session
        if session is None:
            self.frame_label.setText("No project")
            self.pill.clear()
            self.state_label.clear()
            return
        self.view = LandmarkView(session, self.window.frame_for)
        self._container_lay.addWidget(self.view)
        self.view.pointHovered.connect(self.window.show_point_hover)
        session.events.points_changed.connect(lambda live: None if live else self.refresh())
        session.events.frame_changed.connect(lambda key: self.refresh())
        session.events.request.connect(self._on_request)
        self.help.raise_()
        self.refresh()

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
