"""Key bindings of the landmark editor, as plain functions of an :class:`EditorSession`.

As in napari, a binding is a function registered with its keys; the main window
turns each into a ``QAction`` with those shortcuts, and the ``?`` overlay lists
them from here, so the help can never drift from the behaviour.  Tests call the
functions on a session without any window.

Keys use ``QKeySequence`` portable text (``"Ctrl+Z"``, ``"Shift+Right"``).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Binding:
    """One action: its keys, a short help text, and the function run."""

    name: str
    keys: tuple
    help: str
    group: str
    func: Callable


#: Every binding, in the order the help overlay lists them.
BINDINGS: list[Binding] = []


def bind(*keys: str, help: str, group: str):
    """Register the decorated ``func(session)`` under ``keys``."""

    def deco(func):
        BINDINGS.append(Binding(func.__name__, tuple(keys), help, group, func))
        return func

    return deco


def binding(name: str) -> Binding:
    """The binding called ``name`` (its function's name)."""
    for b in BINDINGS:
        if b.name == name:
            return b
    raise KeyError(name)


def groups() -> dict:
    """``{group: [Binding, ...]}`` in registration order."""
    out: dict = {}
    for b in BINDINGS:
        out.setdefault(b.group, []).append(b)
    return out


# ---------------------------------------------------------------- frames
@bind("Right", "D", help="Next frame", group="Frames")
def next_frame(session):
    session.step(1)


@bind("Left", "A", help="Previous frame", group="Frames")
def previous_frame(session):
    session.step(-1)


@bind("Shift+Right", help="10 frames on", group="Frames")
def next_frame_10(session):
    session.step(10)


@bind("Shift+Left", help="10 frames back", group="Frames")
def previous_frame_10(session):
    session.step(-10)


@bind("N", help="Next frame without an annotation", group="Frames")
def next_unannotated(session):
    session.next_unannotated()


@bind("W", help="Next frame to check: the worst-fitting or lost tracked frame", group="Frames")
def next_to_check(session):
    session.next_to_check()


@bind("G", help="Next suggested frame to annotate", group="Frames")
def next_suggested(session):
    session.next_suggested()


@bind("Home", help="First frame of the clip", group="Frames")
def first_frame(session):
    session.first_frame()


@bind("End", help="Last frame of the clip", group="Frames")
def last_frame(session):
    session.last_frame()


@bind("PgDown", help="Next clip (on into the target subject's clips)", group="Frames")
def next_clip(session):
    session.step_clip(1)


@bind("PgUp", help="Previous clip", group="Frames")
def previous_clip(session):
    session.step_clip(-1)


# ---------------------------------------------------------------- editing
@bind("Ctrl+Z", help="Undo (unlimited; shows the frame it changes)", group="Editing")
def undo(session):
    session.undo()


@bind("Ctrl+Shift+Z", "Ctrl+Y", help="Redo", group="Editing")
def redo(session):
    session.redo()


@bind("C", help="Copy the previous annotated frame's points", group="Editing")
def copy_previous(session):
    session.copy_previous()


@bind("S", help="Suggest landmarks (model fit, flow or detection; asks before replacing an annotation)",
      group="Editing")
def suggest(session):
    session.request_suggestion()


@bind("Return", "Enter", help="Accept tracked / suggested points", group="Editing")
def accept(session):
    session.accept()


@bind("Ctrl+Delete", help="Remove this frame's annotation", group="Editing")
def delete_annotation(session):
    session.delete_annotation()


@bind("Alt+Left", help="Nudge the selection 1 px left", group="Editing")
def nudge_left(session):
    session.nudge(-1, 0)


@bind("Alt+Right", help="Nudge the selection 1 px right", group="Editing")
def nudge_right(session):
    session.nudge(1, 0)


@bind("Alt+Up", help="Nudge the selection 1 px up", group="Editing")
def nudge_up(session):
    session.nudge(0, -1)


@bind("Alt+Down", help="Nudge the selection 1 px down", group="Editing")
def nudge_down(session):
    session.nudge(0, 1)


# ---------------------------------------------------------------- selection
@bind("Ctrl+A", help="Select all points", group="Selection")
def select_all(session):
    session.select_all()


@bind("Esc", help="Clear the selection (or close this help)", group="Selection")
def clear_selection(session):
    session.clear_selection()


@bind("]", help="Scale the selection up 5 % about its centre (or drag the handle)", group="Editing")
def scale_up(session):
    session.transform_selection(scale=1.05)


@bind("[", help="Scale the selection down 5 % about its centre", group="Editing")
def scale_down(session):
    session.transform_selection(scale=1 / 1.05)


@bind(".", help="Rotate the selection 2 degrees clockwise about its centre", group="Editing")
def rotate_clockwise(session):
    session.transform_selection(angle=np.deg2rad(2.0))


@bind(",", help="Rotate the selection 2 degrees anticlockwise", group="Editing")
def rotate_anticlockwise(session):
    session.transform_selection(angle=-np.deg2rad(2.0))


@bind("J", help="Select the jaw (or double-click a point: its part)", group="Selection")
def select_jaw(session):
    session.select_part("jaw")


@bind("M", help="Select the mouth", group="Selection")
def select_mouth(session):
    session.select_part("mouth")


@bind("E", help="Select the eyes (again: the right, then the left eye)", group="Selection")
def select_eyes(session):
    session.select_part("eyes")


@bind("B", help="Select the brows", group="Selection")
def select_brows(session):
    session.select_part("brows")


@bind("O", help="Select the nose", group="Selection")
def select_nose(session):
    session.select_part("nose")


# ---------------------------------------------------------------- view
@bind("F", help="Fit the view to the face", group="View")
def fit_to_face(session):
    session.request("fit")


@bind("+", "=", help="Zoom in (or the mouse wheel)", group="View")
def zoom_in(session):
    session.request("zoom_in")


@bind("-", help="Zoom out", group="View")
def zoom_out(session):
    session.request("zoom_out")


@bind("I", help="Show / hide point numbers", group="View")
def toggle_numbers(session):
    session.request("numbers")


@bind("?", "F1", help="Show / hide this list of shortcuts", group="View")
def toggle_help(session):
    session.request("help")


#: Mouse gestures, listed in the help overlay next to the keys.
MOUSE_HELP = (
    ("Drag a point", "Move it (with the selection, if selected)"),
    ("Drag on the image", "Box-select (Shift / Ctrl: add)"),
    ("Ctrl+click", "Add / remove one point from the selection"),
    ("Double-click a point", "Select its face part (jaw, brows, nose, an eye, mouth)"),
    ("Drag the square handle", "Scale and rotate the selection about its centre"),
    ("Wheel", "Zoom at the cursor"),
    ("Middle / right drag", "Pan"),
    ("Hover a point", "Its index and name"),
)
