"""``QUndoStack`` for the editor's plain-Python commands.

The session pushes :class:`curator_gui.model.commands.SetPoints`; this adapter
wraps each in a ``QUndoCommand`` so that the GUI gets Qt's undo machinery
(Edit-menu actions with the command's text, clean state, an undo view) while
the commands themselves stay free of Qt.
"""

from __future__ import annotations

from PySide6.QtCore import Signal
from PySide6.QtGui import QUndoCommand, QUndoStack


class _QtCommand(QUndoCommand):
    """Delegates redo / undo / merging to a plain command."""

    def __init__(self, cmd):
        super().__init__(cmd.text)
        self.cmd = cmd

    def redo(self):
        self.cmd.redo()

    def undo(self):
        self.cmd.undo()

    def id(self):
        return self.cmd.id()

    def mergeWith(self, other):
        return self.cmd.merge_with(other.cmd)


class QtUndoStack(QUndoStack):
    """A ``QUndoStack`` whose ``push`` takes plain commands (unlimited: no undo limit).

    ``applied(verb, text)`` follows every :meth:`undo` and :meth:`redo` ("Undone" or
    "Redone", the command's text): the window has one history, so an undo pressed in
    one step may change another step's data, and the window says what it did.
    """

    applied = Signal(str, str)

    def undo(self):
        text = self.undoText() if self.canUndo() else ""
        super().undo()
        if text:
            self.applied.emit("Undone", text)

    def redo(self):
        text = self.redoText() if self.canRedo() else ""
        super().redo()
        if text:
            self.applied.emit("Redone", text)

    def push(self, cmd):  # same verb as QUndoStack
        super().push(_QtCommand(cmd))

    def next_text(self, which: str) -> str:
        """What ``undo()`` (``which="undo"``) or ``redo()`` would apply, as the Edit menu says it."""
        return self.undoText() if which == "undo" else self.redoText()

    def next_command(self, which: str):
        """The plain command that ``undo()`` (``which="undo"``) or ``redo()`` would apply, or None."""
        i = self.index() - 1 if which == "undo" else self.index()
        cmd = self.command(i) if 0 <= i < self.count() else None
        return getattr(cmd, "cmd", None)

    def can_undo(self) -> bool:
        return self.canUndo()

    def can_redo(self) -> bool:
        return self.canRedo()
