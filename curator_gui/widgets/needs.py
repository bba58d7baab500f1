"""Showing what a step needs and whether the project has it (issue 14: no hidden order of work).

:func:`status_html` draws a :class:`curator_gui.model.readiness.ProjectStatus` as
check-marked lines (the side panel); :class:`NeedsLabel` is a step's one line: the
reason its action cannot run yet, naming the next action, or what is ready.
"""

from __future__ import annotations

import re
from html import escape

from PySide6.QtWidgets import QLabel, QSizePolicy

from curator_gui.model.readiness import BUILD

OK, NO = "#34c759", "#ff9f0a"
BUILD_HELP = (f"{BUILD}: build each subject's model from its annotated frames, then fit it to every "
              "frame of its clips (only what is out of date); progress in the status bar")


def _line(ok: bool, text: str) -> str:
    mark, colour = ("✓", OK) if ok else ("✗", NO)
    return f"<span style='color:{colour}'>{mark}</span> {escape(text)}"


def _lines(items) -> str:
    """Check-marked ``(ok, text)`` items: what is done on one wrapped line (its "(need N)"
    dropped), each thing still missing on a line of its own.  The panel had 13 lines and
    scrolled at 1024x700, hiding the target and the mappings."""
    done = [re.sub(r" \(need \d+\)$", "", t) for ok, t in items if ok]
    out = [_line(True, " · ".join(done))] if done else []
    out += [_line(False, t) for ok, t in items if not ok]
    return "<br>".join(out)


def status_html(status) -> str:
    """The project's status, per subject, then pairs and mappings."""
    parts = []
    for s in status.subjects:
        parts.append(f"<b>{escape(s.name)}</b> <span style='color:#8e8e93'>({s.role})</span><br>{_lines(s.lines())}")
    parts.append(_lines([(status.pairs >= 3, f"{status.pairs} accepted pairs (need 3)"),
                         (bool(status.mappings), "mappings: " + (", ".join(status.mappings) or "none trained"))]))
    return "<br>".join(parts)


class NeedsLabel(QLabel):
    """One line under a step's title: orange with what is missing (and the next action), or green."""

    def __init__(self, parent=None):
        super().__init__(parent)
        self.setWordWrap(True)
        self.setObjectName("needs")
        # Wrapped, never wider than the step: a long reason must not force a sideways scroll.
        self.setSizePolicy(QSizePolicy.Policy.Ignored, QSizePolicy.Policy.Preferred)
        self.setMinimumWidth(120)
        self.show_needs(None)

    def show_needs(self, missing: str | None, ready: str = "") -> None:
        """``missing``: what blocks the step (shown orange); else ``ready`` (green; hidden when empty)."""
        if missing:
            self.setStyleSheet(f"color: {NO};")
            self.setText("Needs: " + missing)
            self.show()
        elif ready:
            self.setStyleSheet(f"color: {OK};")
            self.setText(ready)
            self.show()
        else:
            self.clear()
            self.hide()

    @property
    def missing(self) -> bool:
        return self.isVisible() and self.text().startswith("Needs: ")
