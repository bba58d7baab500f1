"""The ``?`` overlay: every shortcut, read from :mod:`curator_gui.keymap`."""

from __future__ import annotations

import html

from PySide6.QtCore import QEvent, Qt
from PySide6.QtGui import QColor, QKeySequence, QPainter
from PySide6.QtWidgets import QFrame, QGridLayout, QHBoxLayout, QLabel, QScrollArea, QVBoxLayout, QWidget

from curator_gui import keymap


def key_text(key: str) -> str:
    """A key as the platform shows it (``Ctrl+Z`` / ``⌘Z``)."""
    return QKeySequence(key).toString(QKeySequence.SequenceFormat.NativeText) or key


def help_rows() -> list:
    """``[(group, [(keys text, help), ...]), ...]``: the overlay's content (and GUI.md's)."""
    rows = []
    for group, bindings in keymap.groups().items():
        rows.append((group, [(" / ".join(key_text(k) for k in b.keys), b.help) for b in bindings]))
    rows.append(("Mouse", list(keymap.MOUSE_HELP)))
    return rows


class HelpOverlay(QWidget):
    """A translucent panel over its parent listing every shortcut; ``?`` or Esc closes it."""

    def __init__(self, parent: QWidget):
        super().__init__(parent)
        self.setAttribute(Qt.WidgetAttribute.WA_StyledBackground, False)
        outer = QVBoxLayout(self)
        outer.setContentsMargins(40, 28, 40, 28)
        title = QLabel("Keyboard shortcuts")
        title.setStyleSheet("color: white; font-size: 18px; font-weight: 600;")
        outer.addWidget(title)
        hint = QLabel("Press ? or Esc to close. Every edit is saved at once; undo is unlimited.")
        hint.setStyleSheet("color: #c7c7cc; font-size: 12px;")
        outer.addWidget(hint)
        outer.addSpacing(10)
        # The list scrolls when the editor is smaller than it (a 1024x700 screen): squeezed
        # into the space, its rows had overlapped and its texts were cut mid-word.
        self.scroll = QScrollArea()
        self.scroll.setFrameShape(QFrame.Shape.NoFrame)
        self.scroll.setWidgetResizable(True)
        self.scroll.setHorizontalScrollBarPolicy(Qt.ScrollBarPolicy.ScrollBarAlwaysOff)
        self.scroll.setStyleSheet("QScrollArea, QScrollArea > QWidget > QWidget { background: transparent; }")
        self.columns = 0
        self._fill(2)
        outer.addWidget(self.scroll, 1)
        parent.installEventFilter(self)
        self.hide()

    #: Below this width the groups go in one column (two were too narrow to read).
    TWO_COLUMNS_FROM = 900

    def _fill(self, columns: int) -> None:
        """The list of shortcuts in ``columns`` columns of groups (each group into the
        shorter column)."""
        if columns == self.columns:
            return
        self.columns = columns
        self.list = QWidget()
        row = QHBoxLayout(self.list)
        row.setContentsMargins(0, 0, 0, 0)
        row.setSpacing(28)
        # One grid per column: rows of one column never take the height of the other's.
        grids = []
        for _ in range(columns):
            grid = QGridLayout()
            grid.setHorizontalSpacing(28)
            grid.setVerticalSpacing(2)
            grid.setColumnStretch(1, 1)
            row.addLayout(grid, 1)
            grids.append(grid)
        lines = [0] * columns
        top = Qt.AlignmentFlag.AlignTop
        for group, items in help_rows():
            c = lines.index(min(lines))
            grid, line = grids[c], lines[c]
            lines[c] += len(items) + 1
            head = QLabel(group)
            head.setStyleSheet("color: #ffd60a; font-weight: 600; font-size: 13px; padding-top: 6px;")
            grid.addWidget(head, line, 0, 1, 2)
            line += 1
            for keys, text in items:
                k = QLabel(f"<b>{html.escape(keys, quote=False)}</b>")
                k.setStyleSheet("color: white; font-size: 12px;")
                t = QLabel(text)
                t.setTextFormat(Qt.TextFormat.PlainText)
                t.setWordWrap(True)  # a narrow editor wraps the text instead of cutting it
                t.setStyleSheet("color: #e5e5ea; font-size: 12px;")
                grid.addWidget(k, line, 0, Qt.AlignmentFlag.AlignRight | top)
                grid.addWidget(t, line, 1, top)
                line += 1
        for grid, n in zip(grids, lines, strict=True):
            grid.setRowStretch(n, 1)
        self.scroll.setWidget(self.list)  # (the old list is deleted)

    def _fit(self) -> None:
        self.setGeometry(self.parentWidget().rect())
        self._fill(2 if self.width() >= self.TWO_COLUMNS_FROM else 1)

    def toggle(self) -> None:
        self.setVisible(not self.isVisible())
        if self.isVisible():
            self._fit()
            self.raise_()

    def eventFilter(self, obj, event) -> bool:
        if obj is self.parentWidget() and event.type() == QEvent.Type.Resize:
            self._fit()
        return False

    def paintEvent(self, event) -> None:
        p = QPainter(self)
        p.fillRect(self.rect(), QColor(18, 18, 20, 225))

    def mousePressEvent(self, event) -> None:
        self.hide()  # a click anywhere closes the help
