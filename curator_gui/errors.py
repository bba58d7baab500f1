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
    ERRORS_SHOWN.append(error_text(error))
    if _SUPPRESS_DIALOGS:
        return
    box = QMessageBox(QMessageBox.Icon.Warning, title, error_text(error), QMessageBox.StandardButton.Ok, parent)
    box.exec()


#: Every message shown (tests and the screenshot script read it).
ERRORS_SHOWN: list = []
_SUPPRESS_DIALOGS = False


def suppress_dialogs(on: bool = True) -> None:
    """Record errors in :data:`ERRORS_SHOWN` instead of opening a modal dialog (tests)."""
    global _SUPPRESS_DIALOGS
    _SUPPRESS_DIALOGS = on
