"""The export dialog: the options of ``aamcore transfer`` (CLI.md), run off the UI thread.

clip, onto (TARGET_CLIP[:INDEX]), method, layout (target | side-by-side),
landmark overlay and the output file; ``pipeline.transfer_clip`` runs on a
worker with a progress bar and Cancel; at the end the dialog names the file,
with a button that opens its folder.
"""

from __future__ import annotations

from pathlib import Path

from PySide6.QtCore import Qt, QUrl
from PySide6.QtGui import QDesktopServices
from PySide6.QtWidgets import (
    QButtonGroup,
    QCheckBox,
    QComboBox,
    QDialog,
    QFileDialog,
    QFormLayout,
    QHBoxLayout,
    QLabel,
    QLineEdit,
    QPushButton,
    QRadioButton,
    QSpinBox,
    QVBoxLayout,
)

from aamcore.steps.batch import export_name
from aamcore.steps.transfer import MostlyLostError, eye_opening_for, transfer_clip, transfer_methods
from curator_gui.errors import ask, gui_terms
from curator_gui.widgets.batch_panel import show_batch_dialog
from curator_gui.widgets.tools import MUTED, JobBar

METHODS = ("theobald", "ridge", "sparse", "gp")
SCENE_CLIP = -1


#: How the GUI names the project's ``eye_opening`` setting (the Preview's "eyes" list).
EYE_OPENING_LABELS = {"mapped": "as mapped", "geometric": "follow the source"}


def _lost_note(lost: int, scene_lost: int) -> str:
    """What an export did with lost frames (rich text, empty when there were none)."""
    parts = []
    if lost:
        parts.append(f"{lost} source frame{'s' if lost != 1 else ''} lost: "
                     "each shows the last well-tracked face (the target's mean face before the first)")
    if scene_lost:
        parts.append(f"{scene_lost} scene frame{'s' if scene_lost != 1 else ''} lost: "
                     "the face is placed between its well-tracked neighbours")
    if not parts:
        return ""
    return "<br><span style='color:#ff9f0a'>\u26a0 " + "; ".join(parts) + "</span>"


class ExportDialog(QDialog):
    """Export a transfer as H.264 with the source clip's audio.

    Parameters
    ----------
    project : aamcore.project.project.Project
    clip, onto, method : str, optional
        Initial choices (the preview's); ``onto`` may be ``clip`` or ``clip:index``.
    """

    def __init__(self, project, parent=None, clip=None, onto=None, method=None):
        super().__init__(parent)
        self.project = project
        self.result = None
        self.setWindowTitle("Export video")
        self.setMinimumWidth(680)
        lay = QVBoxLayout(self)
        form = QFormLayout()
        form.setLabelAlignment(Qt.AlignmentFlag.AlignRight)

        self.clip_box = QComboBox()
        unseen = set(project.unseen_clips(project.source))
        for c in sorted(project.clip_names(project.source), key=lambda c: (c not in unseen, c)):
            self.clip_box.addItem(f"{c}  (unseen)" if c in unseen else c, c)
        form.addRow("Source clip", self.clip_box)

        onto_row = QHBoxLayout()
        self.onto_box = QComboBox()
        for c in sorted(project.clip_names(project.target)):
            self.onto_box.addItem(c, c)
        self.onto_frame = QSpinBox()
        self.onto_frame.setRange(SCENE_CLIP, 100000)
        self.onto_frame.setSpecialValueText("whole clip")
        self.onto_frame.setValue(SCENE_CLIP)
        self.onto_frame.setToolTip("Hold one frame of the scene, or play the whole clip "
                                   "(held on its last frame if shorter than the source)")
        onto_row.addWidget(self.onto_box, 1)
        onto_row.addWidget(QLabel("frame"))
        onto_row.addWidget(self.onto_frame)
        form.addRow("Onto (target scene)", onto_row)

        self.method_box = QComboBox()
        trained = transfer_methods(project)
        for m in trained or METHODS:
            self.method_box.addItem(m, m)
        form.addRow("Method", self.method_box)

        lrow = QHBoxLayout()
        self.layout_target = QRadioButton("target only")
        self.layout_side = QRadioButton("side by side (source | result)")
        self.layout_target.setChecked(True)
        self._layouts = QButtonGroup(self)
        self._layouts.addButton(self.layout_target)
        self._layouts.addButton(self.layout_side)
        lrow.addWidget(self.layout_target)
        lrow.addWidget(self.layout_side)
        lrow.addStretch(1)
        form.addRow("Layout", lrow)

        self.landmarks = QCheckBox("draw the landmarks")
        form.addRow("Overlay", self.landmarks)

        # The eyes the export makes (the project's eye_opening setting, chosen in the
        # Preview where its effect can be seen; the mean baseline's stay mapped): set by
        # _show_eyes for the method chosen.
        self.eyes_note = QLabel()
        self.eyes_note.setStyleSheet(MUTED)
        form.addRow("Eyes", self.eyes_note)

        orow = QHBoxLayout()
        self.out_edit = QLineEdit()
        self.browse = QPushButton("Browse...")
        self.browse.clicked.connect(self._browse)
        orow.addWidget(self.out_edit, 1)
        orow.addWidget(self.browse)
        form.addRow("Output file", orow)
        lay.addLayout(form)

        self.format_note = QLabel()
        self.format_note.setStyleSheet(MUTED + "font-size: 11px;")
        self.format_note.setWordWrap(True)
        lay.addWidget(self.format_note)
        self.job = JobBar()
        # Its height kept while idle: the buttons below moved down when an export started.
        self.job.setFixedHeight(max(self.job.cancel_button.sizeHint().height(), 22))
        lay.addWidget(self.job)

        self.done_row = QHBoxLayout()
        self.done_label = QLabel()
        self.done_label.setWordWrap(True)
        self.done_label.setTextInteractionFlags(Qt.TextInteractionFlag.TextSelectableByMouse)
        self.open_folder_button = QPushButton("Open folder")
        self.open_folder_button.clicked.connect(self.open_folder)
        self.done_row.addWidget(self.done_label, 1)
        self.done_row.addWidget(self.open_folder_button)
        lay.addLayout(self.done_row)
        self.done_label.hide()
        self.open_folder_button.hide()

        buttons = QHBoxLayout()
        # Many clips x scenes x methods: the batch queue (its own window, widgets/batch_panel.py).
        self.batch_button = QPushButton("Queue batch...")
        self.batch_button.setToolTip("Export many clips onto many scenes with many methods (aamcore batch)")
        self.batch_button.clicked.connect(self.open_batch)
        buttons.addWidget(self.batch_button)
        buttons.addStretch(1)
        self.export_button = QPushButton("Export")
        self.export_button.setDefault(True)
        self.export_button.clicked.connect(self.export)
        self.close_button = QPushButton("Close")
        # Never the default: with Export disabled during an export, a dialog's Enter went to
        # Close and stopped the export without a word.
        self.close_button.setAutoDefault(False)
        self.batch_button.setAutoDefault(False)
        self.close_button.clicked.connect(self.reject)
        buttons.addWidget(self.export_button)
        buttons.addWidget(self.close_button)
        lay.addLayout(buttons)

        # Initial choices: the preview's.
        if clip is not None and self.clip_box.findData(clip) >= 0:
            self.clip_box.setCurrentIndex(self.clip_box.findData(clip))
        if onto:
            oc, _, of = str(onto).partition(":")
            if self.onto_box.findData(oc) >= 0:
                self.onto_box.setCurrentIndex(self.onto_box.findData(oc))
            if of.isdigit():
                self.onto_frame.setValue(int(of))
        if method is not None and self.method_box.findData(method) >= 0:
            self.method_box.setCurrentIndex(self.method_box.findData(method))
        self._auto_name = True
        self.out_edit.textEdited.connect(lambda _: setattr(self, "_auto_name", False))
        for w in (self.clip_box, self.onto_box, self.method_box):
            w.currentIndexChanged.connect(lambda _: self._default_name())
        self.onto_frame.valueChanged.connect(lambda _: self._default_name())
        self.layout_side.toggled.connect(lambda _: self._default_name())
        self.landmarks.toggled.connect(lambda _: self._default_name())
        self.method_box.currentIndexChanged.connect(lambda _: self._show_eyes())
        self.clip_box.currentIndexChanged.connect(lambda _: self._show_format())
        self._default_name()
        self._show_eyes()
        self._show_format()

    # ---------------------------------------------------------------- values
    def onto(self) -> str:
        c = self.onto_box.currentData()
        f = self.onto_frame.value()
        return c if f == SCENE_CLIP else f"{c}:{f}"

    def layout_value(self) -> str:
        return "side-by-side" if self.layout_side.isChecked() else "target"

    def values(self) -> dict:
        """The keyword arguments of ``pipeline.transfer_clip`` (besides project and progress)."""
        return {
            "clip": self.clip_box.currentData(),
            "out": Path(self.out_edit.text()).expanduser(),
            "onto": self.onto(),
            "method": self.method_box.currentData(),
            "layout": self.layout_value(),
            "landmarks": self.landmarks.isChecked(),
        }

    def _show_format(self) -> None:
        clip = self.clip_box.currentData()
        info = self.project.clip(self.project.source, clip) if clip is not None else None
        sound = ("with the source clip's audio" if getattr(info, "has_audio", True)
                 else "silent: the source clip has no sound track")
        self.format_note.setText(f"H.264 at the source clip's fps, one frame per source frame, {sound}.")

    def _show_eyes(self) -> None:
        method = self.method_box.currentData()
        eyes = eye_opening_for(self.project, method)
        why = ("the mean baseline's eyes stay mapped" if method == "mean"
               else "the project's setting: change it in the Preview")
        self.eyes_note.setText(f"{EYE_OPENING_LABELS.get(eyes, eyes)}  ({why})")

    def _default_name(self) -> None:
        if not self._auto_name:
            return
        name = export_name(self.clip_box.currentData(), self.method_box.currentData(), self.onto(),
                           self.layout_value(), self.landmarks.isChecked())
        self.out_edit.setText(str(self.project.exports_dir / name))

    def _browse(self) -> None:
        path, _ = QFileDialog.getSaveFileName(self, "Export video", self.out_edit.text(), "MP4 video (*.mp4)")
        if path:
            self._auto_name = False
            self.out_edit.setText(path if path.lower().endswith(".mp4") else path + ".mp4")

    # ---------------------------------------------------------------- export
    def export(self, allow_lost: bool = False) -> None:
        if self.job.busy:
            return
        v = self.values()
        if not self.out_edit.text().strip():
            self.done_label.setText("Choose an output file")
            self.done_label.show()
            return
        out_path = v["out"]
        replace = f"{out_path.name} already exists in {out_path.parent}.\n\nReplace it with this export?"
        if not allow_lost and out_path.exists() and not ask(self, replace, yes="Replace", no="Keep it",
                                                             title="Replace the video?"):
            self.done_label.setText("Not exported: choose another output file, or export again to replace it")
            self.done_label.show()
            return
        self.result = None
        self.done_label.hide()
        self.open_folder_button.hide()
        self._enable(False)
        clip = v.pop("clip")
        out = v.pop("out")
        self.job.run(_export, self.project, clip, out, label=f"Exporting {clip}", on_result=self._done,
                     allow_lost=allow_lost, **v)
        self.job.finished.connect(self._finished)

    def _enable(self, on: bool) -> None:
        for w in (self.clip_box, self.onto_box, self.onto_frame, self.method_box, self.layout_target,
                  self.layout_side, self.landmarks, self.out_edit, self.browse, self.export_button):
            w.setEnabled(on)

    def _finished(self) -> None:
        try:
            self.job.finished.disconnect(self._finished)
        except (RuntimeError, TypeError):
            pass
        self._enable(True)

    def _done(self, result) -> None:
        if isinstance(result, MostlyLostError):
            # The user decides: fix the track first (the message says how), or export with
            # the lost frames holding the last well-tracked face.
            text = gui_terms(str(result))
            if ask(self, f"{text}\n\nExport anyway? Each lost frame shows the last well-tracked face.",
                   yes="Export anyway", no="Not now", title="Export lost frames?"):
                self.job.finished.connect(lambda: self.export(allow_lost=True), Qt.ConnectionType.SingleShotConnection)
            else:
                self.done_label.setText(f"Not exported: {text}")
                self.done_label.show()
            return
        self.result = result
        path = Path(result.get("path", self.out_edit.text()))
        frames, fps = result.get("frames"), result.get("fps")
        extra = f" ({frames} frames at {fps:g} fps)" if frames is not None and fps else ""
        lost = _lost_note(result.get("lost") or 0, result.get("scene_lost") or 0)
        self.done_label.setText(f"Saved <b>{path.name}</b>{extra}{lost}"
                                f"<br><span style='color:#8e8e93'>{path.parent}</span>")
        self.done_label.show()
        self.open_folder_button.show()

    def open_folder(self) -> None:
        if self.result is None:
            return
        folder = Path(self.result.get("path", self.out_edit.text())).parent
        QDesktopServices.openUrl(QUrl.fromLocalFile(str(folder)))

    def open_batch(self):
        """Open the batch queue with this dialog's scene, method and layout, and close this one."""
        if self.job.busy:
            return None
        self.batch_dialog = show_batch_dialog(self.project, self.parentWidget() or self, onto=self.onto(),
                                              method=self.method_box.currentData(), layout=self.layout_value())
        self.reject()
        return self.batch_dialog

    def reject(self) -> None:
        """Close (Esc, Close, the window's close button); during an export, ask first."""
        if self.job.busy:
            done = self.job.bar.text() if self.job.bar.maximum() > 0 else "starting"
            stop = ask(self, f"{self.values()['out'].name} is being exported ({done}). Stop the export?\n\n"
                       "The file is not written (nothing half-written is left).",
                       yes="Stop the export", no="Keep exporting", still=lambda: self.job.busy,
                       title="Stop the export?")
            if not stop or not self.job.busy:
                # Finished while the question was up: it closed by itself, and this dialog
                # stays, saying the file was saved.
                return
            self.job.cancel()  # nothing half-written remains (the export is atomic)
            parent = self.parentWidget()
            if parent is not None and hasattr(parent.window(), "statusBar"):
                parent.window().statusBar().showMessage(f"Export of {self.values()['out'].name} stopped", 8000)
        super().reject()

    def keyPressEvent(self, event) -> None:
        # Enter while exporting: no button to press (Export is disabled, Close is no default).
        if self.job.busy and event.key() in (Qt.Key.Key_Return, Qt.Key.Key_Enter):
            event.accept()
            return
        super().keyPressEvent(event)


def _export(project, clip, out, progress=None, allow_lost=False, **options):
    """``transfer_clip`` for the dialog: a mostly lost clip comes back as its error, to ask about."""
    try:
        return transfer_clip(project, clip, out, progress=progress, allow_lost=allow_lost, **options)
    except MostlyLostError as e:
        return e
