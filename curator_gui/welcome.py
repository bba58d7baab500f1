"""The page shown when no project is open: new, open, and recent projects."""

from __future__ import annotations

from PySide6.QtCore import QTimer, Signal
from PySide6.QtWidgets import QHBoxLayout, QLabel, QListWidget, QPushButton, QVBoxLayout, QWidget


class WelcomePage(QWidget):
    newRequested = Signal()
    openRequested = Signal()
    recentChosen = Signal(str)

    def __init__(self, parent=None):
        super().__init__(parent)
        outer = QHBoxLayout(self)
        outer.addStretch(1)
        col = QVBoxLayout()
        col.addStretch(1)
        title = QLabel("AAM Curator")
        title.setStyleSheet("font-size: 26px; font-weight: 700;")
        sub = QLabel("Facial performance transfer with Active Appearance Models")
        sub.setStyleSheet("color: #8e8e93; font-size: 13px;")
        col.addWidget(title)
        col.addWidget(sub)
        col.addSpacing(18)
        row = QHBoxLayout()
        new = QPushButton("New project...")
        opn = QPushButton("Open project...")
        for b in (new, opn):
            b.setMinimumHeight(34)
            b.setMinimumWidth(150)
            row.addWidget(b)
        row.addStretch(1)
        new.clicked.connect(self.newRequested)
        opn.clicked.connect(self.openRequested)
        col.addLayout(row)
        col.addSpacing(18)
        self.recent_title = QLabel("Recent projects")
        self.recent_title.setStyleSheet("font-weight: 600;")
        col.addWidget(self.recent_title)
        self.recent = QListWidget()
        self.recent.setMinimumWidth(480)
        self.recent.setMaximumHeight(200)
        # One signal only: a double-click also activates the item, and opening the project
        # refills this list, so a second handler got a deleted item (issue 14).  The text is
        # read now and the project opened after the view's own click handling has returned.
        self.recent.itemActivated.connect(self._chosen)
        col.addWidget(self.recent)
        col.addStretch(2)
        outer.addLayout(col)
        outer.addStretch(1)

    def _chosen(self, item) -> None:
        if item is None:
            return
        text = item.text()
        QTimer.singleShot(0, self, lambda: self.recentChosen.emit(text))

    def set_recent(self, folders) -> None:
        self.recent.clear()
        self.recent.addItems([str(f) for f in folders])
        rows = sum(self.recent.sizeHintForRow(i) for i in range(self.recent.count()))
        self.recent.setFixedHeight(min(rows + 2 * self.recent.frameWidth() + 4, 220))
        empty = not folders
        self.recent_title.setText("No recent projects" if empty else "Recent projects")
        self.recent.setVisible(not empty)
