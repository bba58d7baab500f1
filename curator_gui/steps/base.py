"""The base class of a workflow step (one page of the main window's step stack).

To add a step: write a module in ``curator_gui/steps/`` with a subclass of
:class:`StepWidget`, set ``key``, ``title`` and ``summary``, override the hooks
you need, and list the class in ``curator_gui.steps.STEP_CLASSES``.  The window
builds one instance per step, lists it in the Workflow panel (numbered in list
order), gives it ``Ctrl+<number>``, and calls the hooks below.  A step is built
the first time it is shown (``project_changed`` follows at once if a project is
open), inside a scroll area.
"""

from __future__ import annotations

from PySide6.QtWidgets import QLabel, QSizePolicy, QWidget


class StepWidget(QWidget):
    """One workflow step.

    Attributes
    ----------
    key : str
        Stable identifier (saved in settings as the last step shown).
    title : str
        Shown in the Workflow panel.
    summary : str
        One line: what the user does in this step.
    window : MainWindow
        The main window: ``window.project``, ``window.session`` (the
        :class:`~curator_gui.model.session.EditorSession`, or None),
        ``window.frames`` (the shared frame cache), ``window.run_worker(...)``
        for work off the UI thread, ``window.show_error(exc)``,
        ``window.refresh_project_state()`` after writing project files (tracks...).
    """

    key = "step"
    title = "Step"
    summary = ""
    #: Whether the frame strip (bottom dock) is useful in this step.
    uses_frame_strip = True
    #: Whether the editor's key bindings (frames, edits, undo...) act in this step.
    uses_editor_keys = False

    def __init__(self, window, parent=None):
        super().__init__(parent)
        self.window = window

    # ---- hooks --------------------------------------------------------------------------
    def project_changed(self, project, session) -> None:
        """A project was opened (or closed: both None). Rebuild what depends on it."""

    def activated(self) -> None:
        """The step became the visible page."""

    def deactivated(self) -> None:
        """Another step became the visible page."""

    def status_changed(self, status) -> None:
        """The project's :class:`~curator_gui.model.readiness.ProjectStatus` changed (or is None).

        Enable the step's actions (a disabled one says why in its tooltip) and show
        what the step still needs.
        """


def reset_job(job) -> None:
    """A step's :class:`~curator_gui.widgets.tools.JobBar` back to idle and blank.

    On a project switch the last job's line ("Failed: ...", "Cancelled") belongs to
    the old project: cancel what runs and clear the line.
    """
    if job.busy:
        job.cancel()
    job.bar.hide()
    job.cancel_button.hide()
    job.label.clear()
    job.label.hide()


def warning_label() -> QLabel:
    """The orange, wrapping, hidden-until-needed line a step uses for what it still needs."""
    label = QLabel()
    label.setStyleSheet("color: #ff9f0a;")
    label.setWordWrap(True)
    # A wrapped label asks for its one-line width as a minimum: let the window be narrow.
    label.setSizePolicy(QSizePolicy.Policy.Ignored, QSizePolicy.Policy.Preferred)
    label.hide()
    return label
