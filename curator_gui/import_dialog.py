"""File > Import landmarks...: what ``aamcore import-landmarks`` asks for, as a form.

The form is filled from the file (its format and how many frames it holds) and from the
frame on screen; the import itself is the session's (``EditorSession.import_landmarks``),
so a refused file leaves the form open with the reason under it, as the CLI would print it.
"""

from __future__ import annotations

import html
from collections.abc import Callable
from pathlib import Path

from PySide6.QtCore import Qt
from PySide6.QtWidgets import (
    QApplication,
    QButtonGroup,
    QCheckBox,
    QComboBox,
    QDialog,
    QDialogButtonBox,
    QFormLayout,
    QLabel,
    QLayout,
    QLineEdit,
    QRadioButton,
    QVBoxLayout,
)

from aamcore.errors import AamError
from aamcore.steps.landmarks import landmark_file_summary

#: The file dialog's filter: the formats ``aamcore import-landmarks`` reads.
LANDMARK_FILTER = ("Landmark files (*.pts *.ljson *.json *.xml *.csv);;iBUG points (*.pts);;"
                   "menpo (*.ljson);;Track or COCO JSON (*.json);;dlib XML (*.xml);;CSV (*.csv);;All files (*)")

FORMAT_NAMES = {
    "pts": "iBUG .pts (one frame)", "ljson": "menpo .ljson (one frame)", "dlib_xml": "dlib imglab XML",
    "track_json": "landmark-track JSON (every frame of a clip)", "csv": "CSV", "coco": "COCO keypoints JSON",
}


def _made_for(clips) -> str:
    """" (made for clip 'a')" / " (frames of clips 'a', 'b')": what the file says it holds."""
    if not clips:
        return ""
    names = ", ".join(html.escape(repr(c), quote=False) for c in clips)
    return f" (made for clip {names})" if len(clips) == 1 else f" (frames of clips {names})"


class ImportLandmarksDialog(QDialog):
    """Where a landmark file goes: subject and clip, which frames, annotations or reference.

    Parameters
    ----------
    project : aamcore.project.project.Project
    path : path
        The landmark file (read here for its format and frame count).
    key : FrameKey, optional
        The frame on screen: its clip is chosen, and a one-frame file goes onto it.
    run : callable
        ``run(values) -> str | None``: does the import; a returned text is the reason it
        was refused (the form stays open and shows it), None closes the form.

    Raises
    ------
    AamError
        The file cannot be read as landmarks (before any form is shown).
    """

    def __init__(self, project, path, key=None, run: Callable | None = None, parent=None):
        super().__init__(parent)
        self.setWindowTitle("Import landmarks")
        self.path = Path(path)
        self._run = run
        summary = landmark_file_summary(self.path)
        self.format = summary["format"]
        self.numbered = bool(summary.get("numbered"))  # its entries carry their frame numbers
        lay = QVBoxLayout(self)
        n = summary["frames"]
        about = QLabel(f"<b>{html.escape(self.path.name)}</b>: {FORMAT_NAMES.get(self.format, self.format)}, "
                       f"{n} frame{'s' if n != 1 else ''}"
                       + _made_for(summary.get("clips", [])))
        about.setWordWrap(True)
        about.setToolTip(str(self.path))
        lay.addWidget(about)
        form = QFormLayout()
        self.clip = QComboBox()
        chosen = 0
        for subject, s in project.subjects.items():
            for clip in sorted(s.clips):
                if key is not None and (key.subject, key.clip) == (subject, clip):
                    chosen = self.clip.count()
                self.clip.addItem(f"{subject} / {clip}", (subject, clip))
        # A track JSON (or an exported table) names its clips: the project clip of that
        # name, if there is one.
        named = [i for i in range(self.clip.count()) if self.clip.itemData(i)[1] in summary.get("clips", [])]
        self.clip.setCurrentIndex(named[0] if named else chosen)
        form.addRow("Into", self.clip)
        self.frames = QLineEdit()
        if self.format == "track_json":
            self.frames.setText("every:10")
            hint = "all, every:N or a list such as 0,12,40 (frames of the clip)"
        elif summary.get("numbered"):
            hint = ("empty: the frames the file names (its annotation rows; every row as reference), "
                    "or all, every:N, a list such as 0,12,40")
        elif n == 1:
            self.frames.setText(str(key.index) if key is not None else "0")
            hint = "the frame of the clip these points are for"
        else:
            hint = f"the clip's frames of the file's {n} entries, in order, e.g. 0,12,40"
        self.frames.setPlaceholderText(hint)
        self.frames.setToolTip(hint)
        form.addRow("Frames", self.frames)
        self.as_annotations = QRadioButton("Annotations: the model is built from them (undoable)")
        self.as_reference = QRadioButton("Reference: only to measure the tracking, never trained on")
        self.as_annotations.setChecked(True)
        group = QButtonGroup(self)
        group.addButton(self.as_annotations)
        group.addButton(self.as_reference)
        box = QVBoxLayout()
        box.addWidget(self.as_annotations)
        box.addWidget(self.as_reference)
        form.addRow("As", box)
        self.ignore_checksum = QCheckBox("Import even if the file was made for another video")
        self.ignore_checksum.setVisible(self.format == "track_json")
        form.addRow("", self.ignore_checksum)
        lay.addLayout(form)
        self.message = QLabel()
        self.message.setWordWrap(True)
        self.message.setStyleSheet("color: #ff453a")  # readable on light and dark themes alike
        self.message.setTextInteractionFlags(Qt.TextInteractionFlag.TextSelectableByMouse)
        self.message.setVisible(False)
        lay.addWidget(self.message)
        self.buttons = QDialogButtonBox(QDialogButtonBox.StandardButton.Cancel)
        self.import_button = self.buttons.addButton("Import", QDialogButtonBox.ButtonRole.AcceptRole)
        self.buttons.button(QDialogButtonBox.StandardButton.Cancel).setAutoDefault(False)
        self.import_button.setDefault(True)
        self.buttons.accepted.connect(self.accept)
        self.buttons.rejected.connect(self.reject)
        lay.addWidget(self.buttons)
        self.setMinimumWidth(480)
        # Never smaller than what it shows; a refusal is about the form as it was: a change clears it.
        lay.setSizeConstraint(QLayout.SizeConstraint.SetMinimumSize)
        self.clip.currentIndexChanged.connect(lambda *_: self.show_problem(""))
        self.frames.textEdited.connect(lambda *_: self.show_problem(""))
        self.as_reference.toggled.connect(lambda *_: self.show_problem(""))
        self.ignore_checksum.toggled.connect(lambda *_: self.show_problem(""))

    def values(self) -> dict:
        """The form as ``EditorSession.import_landmarks``'s arguments, and the file's ``format``
        and ``numbered``."""
        subject, clip = self.clip.currentData()
        return {"subject": subject, "clip": clip, "path": self.path, "format": self.format, "numbered": self.numbered,
                "frames": self.frames.text().strip() or None, "reference": self.as_reference.isChecked(),
                "check_checksum": not self.ignore_checksum.isChecked()}

    def show_problem(self, text: str) -> None:
        self.message.setText(text)
        self.message.setVisible(bool(text))
        self.adjustSize()  # grow to the message (the form's rows were squashed under it)

    def accept(self) -> None:
        """Import; stay open with the reason if the file is refused."""
        if self._run is None:
            super().accept()
            return
        QApplication.setOverrideCursor(Qt.CursorShape.WaitCursor)
        try:
            problem = self._run(self.values())
        except AamError as e:  # the caller's run turns these into text; a safety net
            problem = str(e)
        finally:
            QApplication.restoreOverrideCursor()
        if problem:
            self.show_problem(problem)
        else:
            super().accept()
