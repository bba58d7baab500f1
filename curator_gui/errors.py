"""Showing errors to the user: a dialog with the library's one-line message.

:class:`aamcore.errors.AamError` messages are written for users (they name the
file and what was expected), so they are shown as they are, never a traceback.
"""

from __future__ import annotations

from PySide6.QtWidgets import QMessageBox, QWidget

from aamcore.errors import AamError


def error_text(error: BaseException) -> str:
    """The message shown for an error."""
    if isinstance(error, AamError):
        return str(error)
    # Not a user error: still no traceback in the dialog, but say it is a bug.
    return f"Unexpected error ({type(error).__name__}): {error}\nPlease report it; your saved work is safe."


def show_error(parent: QWidget | None, error: BaseException, title: str = "curator-gui") -> None:
    """Show ``error`` in a modal message box (non-blocking under tests: see ``ERRORS_SHOWN``)."""
    show_message(parent, error_text(error), title)


def show_message(parent: QWidget | None, text: str, title: str = "curator-gui") -> None:
    """Show ``text`` in a modal warning box (recorded in ``ERRORS_SHOWN``; no dialog under tests)."""
    ERRORS_SHOWN.append(text)
    if _SUPPRESS_DIALOGS:
        return
    box = QMessageBox(QMessageBox.Icon.Warning, title, text, QMessageBox.StandardButton.Ok, parent)
    box.exec()


def ask(parent: QWidget | None, text: str, yes: str, no: str = "Cancel", title: str = "curator-gui") -> bool:
    """Ask a yes / no question; True for ``yes``.

    Under tests (dialogs suppressed) the question is recorded in ``QUESTIONS_ASKED``
    and answered from ``ANSWERS`` (first in, first out; ``yes`` when it is empty).
    """
    QUESTIONS_ASKED.append(text)
    if _SUPPRESS_DIALOGS:
        return ANSWERS.pop(0) if ANSWERS else True
    box = QMessageBox(QMessageBox.Icon.Question, title, text, QMessageBox.StandardButton.NoButton, parent)
    ok = box.addButton(yes, QMessageBox.ButtonRole.AcceptRole)
    box.addButton(no, QMessageBox.ButtonRole.RejectRole)
    box.setDefaultButton(ok)
    box.exec()
    return box.clickedButton() is ok


#: Every message shown (tests and the screenshot script read it).
ERRORS_SHOWN: list = []
#: Every question asked through :func:`ask`, and the answers tests give (True = yes).
QUESTIONS_ASKED: list = []
ANSWERS: list = []
_SUPPRESS_DIALOGS = False


def suppress_dialogs(on: bool = True) -> None:
    """Record errors in :data:`ERRORS_SHOWN` instead of opening a modal dialog (tests)."""
    global _SUPPRESS_DIALOGS
    _SUPPRESS_DIALOGS = on
