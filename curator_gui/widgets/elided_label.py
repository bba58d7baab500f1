"""A one-line label that ends in "…" where its text does not fit, instead of being cut."""

from __future__ import annotations

from PySide6.QtCore import Qt
from PySide6.QtGui import QPainter
from PySide6.QtWidgets import QLabel, QSizePolicy


class ElidedLabel(QLabel):
    """A QLabel of one line (or of one line per ``\n``) that gives way to its neighbours.

    A plain label with an ``Ignored`` width policy is cut mid-glyph when the window is
    narrow (at 1024 px the pair count under the Correspondences step showed a lone "0");
    this one draws as much of each line as fits and ends it with "…", and its tooltip
    holds the whole text. Lines never wrap, so the label's height is its line count's.
    """

    def __init__(self, text: str = "", parent=None):
        super().__init__(text, parent)
        self.setSizePolicy(QSizePolicy.Policy.Ignored, QSizePolicy.Policy.Preferred)
        self.setToolTip(text)

    def setText(self, text: str) -> None:
        super().setText(text)
        self.setToolTip(text)
        self.update()

    def shown_text(self) -> str:
        """The text as drawn at the label's current width (each line elided on its own)."""
        fm, w = self.fontMetrics(), max(self.width(), 0)
        return "\n".join(fm.elidedText(line, Qt.TextElideMode.ElideRight, w) for line in self.text().split("\n"))

    def paintEvent(self, event) -> None:
        painter = QPainter(self)
        painter.setPen(self.palette().color(self.foregroundRole()))
        painter.drawText(self.rect(), int(self.alignment()), self.shown_text())
