"""The ``?`` overlay: every shortcut, read from :mod:`curator_gui.keymap`."""

from __future__ import annotations

import html

from PySide6.QtCore import QEvent, Qt
from PySide6.QtGui import QColor, QKeySequence, QPainter
from PySide6.QtWidgets import QGridLayout, QLabel, QVBoxLayout, QWidget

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
        grid = QGridLayout()
        grid.setHorizontalSpacing(28)
        grid.setVerticalSpacing(2)
        # Two columns of groups, each group into the shorter column, so the list fits a laptop screen.
        lines = [0, 0]
        for group, items in help_rows():
            c = 0 if lines[0] <= lines[1] else 1
            col, line = 2 * c, lines[c]
            lines[c] += len(items) + 1
            head = QLabel(group)
            head.setStyleSheet("color: #ffd60a; font-weight: 600; font-size: 13px; padding-top: 6px;")
            grid.addWidget(head, line, col, 1, 2)
            line += 1
            for keys, text in items:
                k = QLabel(f"<b>{html.escape(keys, quote=False)}</b>")
                k.setStyleSheet("color: white; font-size: 12px;")
                t = QLabel(text)
                t.setTextFormat(Qt.TextFormat.PlainText)
                t.setStyleSheet("color: #e5e5ea; font-size: 12px;")
                grid.addWidget(k, line, col, Qt.AlignmentFlag.AlignRight)
                grid.addWidget(t, line, col + 1)
                line += 1
        grid.setColumnStretch(1, 1)
        grid.setColumnStretch(3, 1)
        outer.addLayout(grid)
        outer.addStretch(1)
        parent.installEventFilter(self)
        self.hide()

    def toggle(self) -> None:
        self.setVisible(not self.isVisible())
        if self.isVisible():
            self.setGeometry(self.parentWidget().rect())
            self.raise_()

    def eventFilter(self, obj, event) -> bool:
        if obj is self.parentWidget() and event.type() == QEvent.Type.Resize:
            self.setGeometry(self.parentWidget().rect())
        return False

    def paintEvent(self, event) -> None:
        p = QPainter(self)
        p.fillRect(self.rect(), QColor(18, 18, 20, 225))

    def mousePressEvent(self, event) -> None:
        self.hide()  # a click anywhere closes the help
