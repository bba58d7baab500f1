"""The New-project dialog: what ``aamcore init`` asks for, as a form."""

from __future__ import annotations

from pathlib import Path

from PySide6.QtCore import Qt
from PySide6.QtWidgets import (
    QCheckBox,
    QDialog,
    QDialogButtonBox,
    QFileDialog,
    QFormLayout,
    QGroupBox,
    QHBoxLayout,
    QLabel,
    QLineEdit,
    QListWidget,
    QPushButton,
    QVBoxLayout,
    QWidget,
)

from aamcore.io.video import VIDEO_SUFFIXES

#: The file dialogs' filter for video files (Qt matches it case-insensitively: a phone's
#: ``IMG_0001.MOV`` is listed).
VIDEO_FILTER = f"Videos ({' '.join('*' + s for s in VIDEO_SUFFIXES)});;All files (*)"


class SubjectBox(QGroupBox):
    """A subject's name and its video files."""

    def __init__(self, title: str, default_name: str, parent=None):
        super().__init__(title, parent)
        lay = QVBoxLayout(self)
        form = QFormLayout()
        self.name = QLineEdit(default_name)
        self.name.setPlaceholderText("letters, digits, _ - .")
        form.addRow("Name", self.name)
        lay.addLayout(form)
        self.clips = QListWidget()
        self.clips.setMinimumHeight(110)
        self.clips.setSelectionMode(QListWidget.SelectionMode.ExtendedSelection)
        lay.addWidget(self.clips)
        row = QHBoxLayout()
        add = QPushButton("Add videos...")
        remove = QPushButton("Remove")
        add.clicked.connect(self._add)
        remove.clicked.connect(self._remove)
        row.addWidget(add)
        row.addWidget(remove)
        row.addStretch(1)
        lay.addLayout(row)

    def _add(self) -> None:
        title = f"Videos of {self.name.text() or 'the subject'}"
        files, _ = QFileDialog.getOpenFileNames(self, title, "", VIDEO_FILTER)
        self.add_files(files)

    def add_files(self, files) -> None:
        have = {self.clips.item(i).text() for i in range(self.clips.count())}
        for f in files:
            if str(f) not in have:
                self.clips.addItem(str(f))

    def _remove(self) -> None:
        for item in self.clips.selectedItems():
            self.clips.takeItem(self.clips.row(item))

    def files(self) -> list:
        return [Path(self.clips.item(i).text()) for i in range(self.clips.count())]


class NewProjectDialog(QDialog):
    """Choose the project folder, the source and target subjects and their clips.

    ``values()`` gives the arguments of ``Project.create``; the window runs it
    off the UI thread (probing and copying videos takes time) and shows any
    :class:`aamcore.errors.ProjectError` in a dialog.
    """

    def __init__(self, parent=None, start_dir: str = ""):
        super().__init__(parent)
        self.setWindowTitle("New project")
        self.setMinimumWidth(620)
        lay = QVBoxLayout(self)
        intro = QLabel(
            "A project holds a <b>source</b> subject (whose performance is transferred) and a "
            "<b>target</b> subject (who receives it), each with video clips. Clips are named by their file's stem."
        )
        intro.setWordWrap(True)
        lay.addWidget(intro)
        form = QFormLayout()
        folder_row = QWidget()
        fr = QHBoxLayout(folder_row)
        fr.setContentsMargins(0, 0, 0, 0)
        self.folder = QLineEdit(start_dir)
        self.folder.setPlaceholderText("a new or empty folder")
        browse = QPushButton("Choose...")
        browse.clicked.connect(self._choose_folder)
        fr.addWidget(self.folder, 1)
        fr.addWidget(browse)
        form.addRow("Project folder", folder_row)
        lay.addLayout(form)
        subjects = QHBoxLayout()
        self.source = SubjectBox("Source subject", "source")
        self.target = SubjectBox("Target subject", "target")
        subjects.addWidget(self.source)
        subjects.addWidget(self.target)
        lay.addLayout(subjects, 1)
        # A message shown after a refused "Create project" follows the form as it is
        # corrected (it said "Choose a project folder." after the folder was chosen).
        self.folder.textChanged.connect(self._recheck)
        for box in (self.source, self.target):
            box.name.textChanged.connect(self._recheck)
            box.clips.model().rowsInserted.connect(self._recheck)
            box.clips.model().rowsRemoved.connect(self._recheck)
        self.link = QCheckBox("Link the videos instead of copying them (saves space; the originals must stay put)")
        lay.addWidget(self.link)
        self.error = QLabel()
        self.error.setStyleSheet("color: #ff453a;")
        self.error.setWordWrap(True)
        # Room for two lines kept: a message appearing does not move the buttons under the mouse.
        self.error.setMinimumHeight(2 * self.error.fontMetrics().lineSpacing())
        self.error.setAlignment(Qt.AlignmentFlag.AlignLeft | Qt.AlignmentFlag.AlignTop)
        lay.addWidget(self.error)
        buttons = QDialogButtonBox(QDialogButtonBox.StandardButton.Ok | QDialogButtonBox.StandardButton.Cancel)
        buttons.button(QDialogButtonBox.StandardButton.Ok).setText("Create project")
        buttons.accepted.connect(self._accept)
        buttons.rejected.connect(self.reject)
        lay.addWidget(buttons, 0, Qt.AlignmentFlag.AlignRight)

    def _choose_folder(self) -> None:
        d = QFileDialog.getExistingDirectory(self, "Project folder (new or empty)")
        if d:
            self.folder.setText(d)

    def problem(self) -> str:
        """What is missing from the form ('' when it can be submitted)."""
        if not self.folder.text().strip():
            return "Choose a project folder."
        for box in (self.source, self.target):
            if not box.name.text().strip():
                return f"Name the {box.title().split()[0].lower()} subject."
            if not box.files():
                return f"Add at least one video to the {box.title().split()[0].lower()} subject."
        if self.source.name.text().strip() == self.target.name.text().strip():
            return "The source and target subjects need different names."
        return ""

    def _recheck(self, *_) -> None:
        if self.error.text():
            self.error.setText(self.problem())

    def _accept(self) -> None:
        p = self.problem()
        if p:
            self.error.setText(p)
            return
        self.accept()

    def values(self) -> dict:
        """Keyword arguments of ``Project.create``."""
        return {
            "root": Path(self.folder.text().strip()).expanduser(),
            "source": (self.source.name.text().strip(), self.source.files()),
            "target": (self.target.name.text().strip(), self.target.files()),
            "link": self.link.isChecked(),
        }
