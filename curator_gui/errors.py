"""Showing errors to the user: a dialog with the library's one-line message.

:class:`aamcore.errors.AamError` messages are written for users (they name the
file and what was expected), so they are shown as they are, never a traceback.
"""

from __future__ import annotations

import re
from collections.abc import Callable

from PySide6.QtCore import QTimer
from PySide6.QtWidgets import QMessageBox, QWidget

from aamcore.errors import AamError

#: The library's command-line hints and what the GUI says instead (the next action, in GUI terms).
GUI_HINTS = (
    (re.compile(r"run 'aamcore build'( first)?"),
     "use Build models and track clips (Reference step, or Project menu)"),
    (re.compile(r"run 'aamcore track[^']*'( first)?"),
     "use Build models and track clips (Reference step, or Project menu)"),
    (re.compile(r"run 'aamcore train[^']*'( first)?"), "use Train and evaluate in the Train step"),
    (re.compile(r"run 'aamcore accept --auto'"), "use Choose N automatically in the Correspondences step"),
    (re.compile(r"run 'aamcore (ssim|candidates)[^']*'( first)?"), "use Compute SSIM in the Correspondences step"),
    (re.compile(r"run 'aamcore [^']*'"), "use the workflow steps on the left, in order"),
    (re.compile(r"use --ignore-checksum to import anyway"),
     "tick 'Import even if the file was made for another video' to import anyway"),
    (re.compile(r"--frames '([^']*)'"), r"Frames '\1'"),
    (re.compile(r"say which with --frames"), "say which in Frames"),
    (re.compile(r"but --frames names"), "but Frames names"),
    (re.compile(r"check the clip and its track, or pass --allow-lost to transfer anyway"),
     "annotate a few of its frames in the Landmarks step (W: Next frame to check), then Build models "
     "and track clips again"),
    (re.compile(r"annotate some first$"),
     "annotate at least 5 frames in the Landmarks step (S suggests the points)"),
    (re.compile(r"\(need at least (\d+)\)$"),
     r"(need at least \1): annotate more frames of that subject in the Landmarks step"),
    (re.compile(r"annotate frames with different expressions$"),
     "annotate frames with different expressions in the Landmarks step"),
)
#: Library messages that name no next step, and the one the GUI adds.
GUI_NEXT = (
    (re.compile(r"landmarks must be a finite"),
     "The tracker lost the face on this frame, so there are no landmarks to transfer onto or from: "
     "annotate a few frames of that clip in the Landmarks step, then Build models and track clips again."),
)


def gui_terms(text: str) -> str:
    """A library message with its command-line hints replaced by the GUI's action names."""
    for pattern, repl in GUI_HINTS:
        text = pattern.sub(repl, text)
    for pattern, extra in GUI_NEXT:
        if pattern.search(text):
            text = f"{extra}\n\n({text})"
    return text


def error_text(error: BaseException) -> str:
    """The message shown for an error (library messages in GUI terms)."""
    if isinstance(error, AamError):
        return gui_terms(str(error))
    # Not a user error: still no traceback in the dialog, but say it is a bug.
    return f"Unexpected error ({type(error).__name__}): {error}\nPlease report it; your saved work is safe."


def show_error(parent: QWidget | None, error: BaseException, title: str = "Error") -> None:
    """Show ``error`` in a modal message box (non-blocking under tests: see ``ERRORS_SHOWN``).

    A filter of :data:`ERROR_FILTERS` may take the error instead (e.g. one already
    reported, shown as a status line rather than a dialog per frame).
    """
    for f in list(ERROR_FILTERS):
        if f(error):
            return
    show_message(parent, error_text(error), title)


def show_message(parent: QWidget | None, text: str, title: str = "Error") -> None:
    """Show ``text`` in a modal warning box (recorded in ``ERRORS_SHOWN``; no dialog under tests)."""
    ERRORS_SHOWN.append(text)
    if _SUPPRESS_DIALOGS:
        return
    box = QMessageBox(QMessageBox.Icon.Warning, title, text, QMessageBox.StandardButton.Ok, parent)
    box.exec()


def show_info(parent: QWidget | None, text: str, title: str) -> None:
    """Show ``text`` in a modal information box (recorded in ``INFOS_SHOWN``; no dialog under tests)."""
    INFOS_SHOWN.append(text)
    if _SUPPRESS_DIALOGS:
        return
    QMessageBox.information(parent, title, text)


def ask(parent: QWidget | None, text: str, yes: str, no: str = "Cancel", title: str = "Question",
        still: Callable[[], bool] | None = None) -> bool | None:
    """Ask a yes / no question; True for ``yes``.

    ``no`` is the default button: the questions asked are about replacing a file,
    stopping work or going on despite a warning, and a reflexive Enter must not do that.
    ``still``: whether the question still applies ("Stop the export?" while it runs); it
    is checked four times a second, and once it is False the question closes by itself
    and None is returned (a question left up after the work ended said the wrong thing).
    Under tests (dialogs suppressed) the question is recorded in ``QUESTIONS_ASKED``
    and answered from ``ANSWERS`` (first in, first out; ``yes`` when it is empty).
    """
    QUESTIONS_ASKED.append(text)
    if _SUPPRESS_DIALOGS:
        return ANSWERS.pop(0) if ANSWERS else True
    box = QMessageBox(QMessageBox.Icon.Question, title, text, QMessageBox.StandardButton.NoButton, parent)
    ok = box.addButton(yes, QMessageBox.ButtonRole.AcceptRole)
    box.setDefaultButton(box.addButton(no, QMessageBox.ButtonRole.RejectRole))
    ended = []
    if still is not None:
        timer = QTimer(box)
        timer.setInterval(250)

        def check():
            if not still():
                ended.append(True)
                box.done(0)

        timer.timeout.connect(check)
        timer.start()
    box.exec()
    if ended:
        return None
    return box.clickedButton() is ok


#: Every message shown (tests and the screenshot script read it).
ERRORS_SHOWN: list = []
#: Every information box shown (Help > About...).
INFOS_SHOWN: list = []
#: ``filter(error) -> bool``: True when the filter has dealt with the error (no dialog).
ERROR_FILTERS: list = []
#: Every question asked through :func:`ask`, and the answers tests give (True = yes).
QUESTIONS_ASKED: list = []
ANSWERS: list = []
_SUPPRESS_DIALOGS = False


def suppress_dialogs(on: bool = True) -> None:
    """Record errors in :data:`ERRORS_SHOWN` instead of opening a modal dialog (tests)."""
    global _SUPPRESS_DIALOGS
    _SUPPRESS_DIALOGS = on
