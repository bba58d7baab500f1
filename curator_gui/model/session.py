"""The landmark editor's state and verbs, without Qt.

:class:`EditorSession` is what the key bindings and the Qt view talk to: the
current frame, the points shown on it (annotation, tracked fit, or suggestion),
the selection, and every edit as an undoable :class:`~.commands.SetPoints`.
Edits are saved atomically as soon as they are made (and undone / redone).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from aamcore.annotation.complete import complete_shape
from aamcore.errors import AamError
from aamcore.markup import IBUG68
from aamcore.steps.landmarks import completion_shape_model, import_landmarks, parse_frames, review_frames
from curator_gui.model.commands import SetMany, SetPoints, is_noop, new_gesture
from curator_gui.model.store import LOST, AnnotationStore, FrameKey

#: What the points on screen are.
ANNOTATION, TRACKED, SUGGESTION, EMPTY = "annotation", "tracked", "suggestion", "none"

#: How the info bar names a suggestion's kind (``Suggestion.kind`` of aamcore.steps.run).
SUGGESTION_KINDS = {
    "aam": "AAM fit",
    "flow": "Nearest annotation carried by optical flow",
    "detector": "Mean shape on the detected face",
    "previous": "Points of a nearby annotated frame",
}

#: Face parts one key (or a double-click on one of their points) selects: iBUG 68 indices.
PARTS = {
    "jaw": tuple(range(0, 17)),
    "brows": tuple(range(17, 27)),
    "nose": tuple(range(27, 36)),
    "right_eye": tuple(range(36, 42)),
    "left_eye": tuple(range(42, 48)),
    "mouth": tuple(range(48, 68)),
}


def part_of(index: int) -> str:
    """The face part (a key of :data:`PARTS`) point ``index`` belongs to."""
    for name, idx in PARTS.items():
        if index in idx:
            return name
    raise IndexError(index)


def transform_about_centre(points: np.ndarray, scale: float = 1.0, angle: float = 0.0) -> np.ndarray:
    """``points`` scaled and rotated (radians, counter-clockwise on screen is negative y)
    about their centroid."""
    c = points.mean(0)
    ca, sa = np.cos(angle), np.sin(angle)
    r = np.array([[ca, -sa], [sa, ca]])
    return (points - c) @ r.T * scale + c


class Event:
    """A tiny signal: ``connect(callback)``, ``emit(*args)``."""

    def __init__(self):
        self._callbacks: list = []

    def connect(self, callback) -> None:
        self._callbacks.append(callback)

    def disconnect(self, callback) -> None:
        self._callbacks.remove(callback)

    def emit(self, *args) -> None:
        for f in list(self._callbacks):
            f(*args)


class Events:
    """The session's events.

    Attributes
    ----------
    frame_changed(key)
        Another frame is shown (the image must change).
    points_changed(live)
        The points shown changed; ``live`` is True during a drag preview.
    selection_changed()
        The set of selected points changed.
    message(text)
        A short status-bar message.
    error(exception)
        An :class:`AamError` to show in a dialog.
    request(name)
        A view request: ``"fit"``, ``"zoom_in"``, ``"zoom_out"``, ``"help"``.
    suggestion_busy(bool)
        A suggestion started / finished.
    annotated(key)
        An edit of the user made or changed frame ``key``'s annotation (not undo / redo):
        what the background rebuild counts.
    imported(subject, n)
        ``n`` frames of ``subject`` were annotated at once from a file (not undo / redo);
        the background rebuild counts them as ``n`` edits.
    """

    def __init__(self):
        for name in ("frame_changed", "points_changed", "selection_changed", "message", "error", "request",
                     "suggestion_busy", "annotated", "imported"):
            setattr(self, name, Event())


class LandmarkDocument:
    """What the editor shows on one frame.

    Attributes
    ----------
    key : FrameKey or None
    points : ndarray (68, 2) or None
        The points drawn (None: nothing to draw yet).
    kind : str
        ``"annotation"``, ``"tracked"``, ``"suggestion"`` or ``"none"``.
    confidence : float or None
        A suggestion's confidence in [0, 1].
    source : str or None
        A suggestion's kind: ``"detector"``, ``"aam"`` or ``"previous"``.
    selection : set of int
        Selected point indices (kept across frames: the same points are usually
        corrected on the next frame too).
    """

    def __init__(self):
        self.key = None
        self.points = None
        self.kind = EMPTY
        self.confidence = None
        self.source = None
        self.selection: set = set()


class EditorSession:
    """The landmark editor on one project.

    Parameters
    ----------
    project : aamcore.project.project.Project
        The open project.
    undo_stack : curator_gui.undo.QtUndoStack
        Where the edits go (``push(cmd)``, ``undo()``, ``redo()``): the window's
        ``QUndoStack``.
    suggester : callable, optional
        ``suggester(key, done)``: computes a suggestion for a frame, possibly off
        the UI thread, and later calls ``done(key, suggestion)`` or
        ``done(key, error)``.  None: suggestions are unavailable.
    """

    markup = IBUG68

    def __init__(self, project, undo_stack, suggester=None):
        self.project = project
        self.store = AnnotationStore(project)
        self.undo_stack = undo_stack
        self.suggester = suggester
        self.suggestions: dict = {}  # FrameKey -> Suggestion (kept so undoing an accept shows it again)
        self.doc = LandmarkDocument()
        self.events = Events()
        self._nudge = None  # (gesture, key, indices) of the running arrow-key nudge
        self.busy_suggesting = False
        self._suggest_next = False  # S (or a new frame) while a suggestion was being computed
        #: Predict-then-correct: moving to a frame with no landmarks asks for a prediction.
        self.auto_predict = False
        #: ``confirm(question, on_yes)``: asked before a suggestion replaces an annotation;
        #: calls ``on_yes()`` if the user agrees (the step shows a non-blocking dialog;
        #: None: never replace, say so instead).
        self.confirm = None
        self._asked_annotated: tuple = (None, True)  # (frame, annotated when its suggestion was asked for)
        #: Frames the tool suggested annotating (``aamcore.steps.landmarks.suggest_frames``).
        self.suggested: list = []
        self._part_cycle = None  # (part name, next) of the eye key cycling both / right / left
        self._transform = None  # (gesture, key, indices) of a running scale / rotate
        self._checked: set = set()  # frames "Next frame to check" showed since the last track
        #: "The rest follows": correcting a prediction, the untouched points are re-placed
        #: from the dragged ones and the subject's shape model after every drag.
        self.complete_rest = False
        self._pass = None  # (key, points, dragged mask, points as shown) of the prediction being corrected
        self._shape_models: dict = {}  # subject -> (annotation count, ShapeModel or None)

    # ------------------------------------------------------------------ navigation
    @property
    def key(self):
        return self.doc.key

    def goto(self, key) -> None:
        """Show frame ``key`` (a FrameKey or ``(subject, clip, index)``)."""
        key = FrameKey(key[0], key[1], int(key[2]))
        n = self.project.clip(key.subject, key.clip).n_frames
        key = key._replace(index=min(max(key.index, 0), n - 1))
        changed = key != self.doc.key
        self.doc.key = key
        self._nudge = None
        self._transform = None
        if changed:
            self._pass = None
        self._load()
        if changed:
            self.events.frame_changed.emit(key)
        self.events.points_changed.emit(False)
        if changed and self.auto_predict and self.doc.kind == EMPTY and self.can_suggest and not self.busy_suggesting:
            self.request_suggestion()

    def step(self, n: int) -> None:
        """Move ``n`` frames within the clip (clamped at its ends)."""
        if self.key is not None:
            self.goto(self.key._replace(index=self.key.index + n))

    def first_frame(self) -> None:
        if self.key is not None:
            self.goto(self.key._replace(index=0))

    def last_frame(self) -> None:
        if self.key is not None:
            n = self.project.clip(self.key.subject, self.key.clip).n_frames
            self.goto(self.key._replace(index=n - 1))

    def step_clip(self, n: int) -> None:
        """Move to frame 0 of the clip ``n`` clips on: the subjects' clips in the browser's
        order (the source's by name, then the target's), so PgDown goes on from the source's
        last clip to the target's first (it stopped there without a word)."""
        if self.key is None:
            return
        order = [(s, c) for s in self.project.subjects for c in self.project.clip_names(s)]
        here = order.index((self.key.subject, self.key.clip))
        i = min(max(here + n, 0), len(order) - 1)
        if i == here:
            self.events.message.emit("This is the " + ("last" if n > 0 else "first") + " clip")
        else:
            self.goto(FrameKey(*order[i], 0))

    def next_unannotated(self) -> None:
        """Jump to the next frame of the subject that has no annotation."""
        if self.key is None:
            return
        k = self.store.next_unannotated(self.key)
        if k is None:
            self.events.message.emit(f"Every frame of {self.key.subject} is annotated")
        else:
            self.goto(k)

    # ------------------------------------------------------------------ what is shown
    def image_size(self):
        """(width, height) of the current clip."""
        c = self.project.clip(self.key.subject, self.key.clip)
        return c.width, c.height

    def _load(self) -> None:
        """Fill the document from disk: annotation > suggestion > tracked fit > nothing."""
        d, key = self.doc, self.doc.key
        d.confidence = d.source = None
        pts = None
        try:
            pts = self.store.annotation(key)
        except AamError as e:
            self.events.error.emit(e)
        if pts is not None:
            d.points, d.kind = pts, ANNOTATION
            return
        s = self.suggestions.get(key)
        if s is not None:
            d.points, d.kind = np.array(s.points, dtype=float), SUGGESTION
            d.confidence, d.source = float(s.confidence), str(s.kind)
            return
        try:
            pts = self.store.tracked_points(key)
        except AamError as e:
            self.events.error.emit(e)
        if pts is not None:
            d.points, d.kind = pts, TRACKED
        else:
            d.points, d.kind = None, EMPTY

    def state_text(self) -> str:
        """One line saying what the points on screen are, for the info bar."""
        d = self.doc
        if d.kind == ANNOTATION:
            return "Every edit is saved as you make it"
        if d.kind == TRACKED:
            return "Fitted by tracking, not annotated: correct it, or Enter to accept"
        # A frame the tracker lost says so first: its badge reads SUGGESTION or NO LANDMARKS,
        # and "Next frame to check" brought the user here because it was lost.
        lost = "Lost by the tracker. " if self.key is not None and self.store.state(self.key) == LOST else ""
        if d.kind == SUGGESTION:
            what = SUGGESTION_KINDS.get(d.source, f"Suggestion ({d.source})")
            return f"{lost}{what}, confidence {d.confidence:.2f}: correct it, or Enter to accept"
        if self.suggester is not None:
            return f"{lost}No landmarks yet: S to suggest, C to copy the previous annotated frame"
        return f"{lost}No landmarks yet: C to copy the previous annotated frame"

    # ------------------------------------------------------------------ selection
    def select(self, indices, add: bool = False) -> None:
        """Select points (``add``: toggle them into the current selection)."""
        indices = {int(i) for i in indices}
        if add:
            sel = self.doc.selection ^ indices
        else:
            sel = indices
        if sel != self.doc.selection:
            self.doc.selection = sel
            self._nudge = None
            self.events.selection_changed.emit()

    def select_all(self) -> None:
        self.select(range(self.markup.n_points))

    def clear_selection(self) -> None:
        self.select(())

    def select_part(self, name: str) -> None:
        """Select one face part (``PARTS``); ``"eyes"`` cycles both eyes, the right, the left."""
        if name == "eyes":
            order = ("eyes", "right_eye", "left_eye")
            cur = self._part_cycle if self._part_cycle in order else None
            name = order[(order.index(cur) + 1) % 3] if cur is not None and self.doc.selection == set(
                self._part_indices(cur)) else "eyes"
            self._part_cycle = name
        self.select(self._part_indices(name))
        self.events.message.emit(f"Selected the {name.replace('_', ' ')} ({len(self.doc.selection)} points)")

    def _part_indices(self, name: str) -> tuple:
        return PARTS["right_eye"] + PARTS["left_eye"] if name == "eyes" else PARTS[name]

    def select_part_of(self, index: int) -> None:
        """Select the face part point ``index`` belongs to (double-click on a point)."""
        self._part_cycle = None
        self.select_part(part_of(int(index)))

    def point_label(self, i: int) -> str:
        """``"37 right_eye 1 (upper)"`` for point 36: the iBUG number (1-68, as the scheme's
        figure counts), name and face part (``Markup.label``)."""
        return self.markup.label(i)

    # ------------------------------------------------------------------ edits
    def clamp(self, points) -> np.ndarray:
        """Keep points on the image (a point dragged off it would not validate on save)."""
        w, h = self.image_size()
        p = np.array(points, dtype=float)
        p[..., 0] = np.clip(p[..., 0], 0.0, w - 1.0)
        p[..., 1] = np.clip(p[..., 1], 0.0, h - 1.0)
        return p

    def preview_move(self, indices, positions) -> None:
        """Show points at new positions during a drag, without saving (the change in progress)."""
        if self.doc.points is None:
            return
        p = self.doc.points.copy()
        p[list(indices)] = self.clamp(positions)
        self.doc.points = p
        self.events.points_changed.emit(True)

    def cancel_preview(self) -> None:
        """Drop a drag in progress (Escape during a drag)."""
        self._load()
        self.events.points_changed.emit(False)

    def move_points(self, indices, positions, gesture=None) -> None:
        """Move points to ``positions`` as one undoable, saved edit.

        On a tracked frame or a suggestion, the edited points become the
        frame's annotation (undo removes it again).
        """
        if self.doc.points is None or len(indices) == 0:
            return
        indices = [int(i) for i in indices]
        after = self.doc.points.copy()
        wanted = np.asarray(positions, dtype=float).reshape(len(indices), 2)
        after[indices] = self.clamp(wanted)
        # A point pulled off the image (held at its edge) says nothing of where the others
        # go: completing from it tore the face (brows split, the mouth turned).
        if np.allclose(after[indices], wanted):
            after = self._complete(indices, after)
        n = len(indices)
        text = f"Move point {self.point_label(indices[0])}" if n == 1 else f"Move {n} points"
        if self.doc.kind != ANNOTATION:
            text += " (makes an annotation)"
        self._push(after, text, gesture=gesture, indices=indices)

    def _complete(self, indices, after) -> np.ndarray:
        """With ``complete_rest``, the points not dragged yet on a prediction follow the
        dragged ones (``aamcore.annotation.complete``); else ``after`` unchanged."""
        key = self.key
        in_pass = self._pass is not None and self._pass[0] == key
        if not self.complete_rest or not (in_pass or self.doc.kind in (TRACKED, SUGGESTION)):
            return after
        if not in_pass:
            shown = self.doc.points.copy()
            self._pass = (key, shown.copy(), np.zeros(len(after), bool), shown)
        _, base, fixed, original = self._pass
        base[indices] = after[indices]
        fixed[indices] = True
        return self.clamp(complete_shape(base, fixed, self.shape_model(key.subject), original=original))

    def shape_model(self, subject):
        """The completion's shape model of ``subject`` (a PCA of its annotations), cached
        until its number of annotations changes."""
        n = len(self.project.annotated_frames(subject))
        got = self._shape_models.get(subject)
        if got is None or got[0] != n:
            try:
                model = completion_shape_model(self.project, subject)
            except (AamError, ValueError):
                model = None
            got = self._shape_models[subject] = (n, model)
        return got[1]

    def nudge(self, dx: float, dy: float) -> None:
        """Move the selection by (dx, dy) pixels; a run of nudges is one undo step."""
        sel = sorted(self.doc.selection)
        if self.doc.points is None or not sel:
            self.events.message.emit("Select points first (click, or drag a box round them)")
            return
        state = (self.key, tuple(sel))
        if self._nudge is None or self._nudge[1:] != state:
            self._nudge = (new_gesture(), *state)
        pos = self.doc.points[sel] + np.array([dx, dy])
        self.move_points(sel, pos, gesture=self._nudge[0])

    def transform_selection(self, scale: float = 1.0, angle: float = 0.0, gesture=None) -> None:
        """Scale and rotate the selection about its centre (one undoable edit; a run of
        key presses on the same selection merges into one undo step)."""
        sel = sorted(self.doc.selection)
        if self.doc.points is None or len(sel) < 2:
            self.events.message.emit("Select two or more points to scale or rotate (e.g. M for the mouth)")
            return
        if gesture is None:
            state = (self.key, tuple(sel))
            if self._transform is None or self._transform[1:] != state:
                self._transform = (new_gesture(), *state)
            gesture = self._transform[0]
        pos = transform_about_centre(self.doc.points[sel], scale, angle)
        self.move_points(sel, pos, gesture=gesture)

    def accept(self) -> None:
        """Make the tracked or suggested points shown the frame's annotation."""
        if self.doc.kind in (TRACKED, SUGGESTION):
            what = "tracked points" if self.doc.kind == TRACKED else "suggestion"
            self._push(self.clamp(self.doc.points), f"Accept {what} as annotation")
        elif self.doc.kind == ANNOTATION:
            self.events.message.emit("This frame is already annotated")
        else:
            self.events.message.emit("Nothing to accept on this frame")

    def copy_previous(self) -> None:
        """Put the points of the previous annotated frame on this one (one undo step)."""
        if self.key is None:
            return
        src = self.store.previous_annotated(self.key)
        if src is None:
            self.events.message.emit("No annotated frame before this one to copy from")
            return
        try:
            pts = self.store.annotation(src)
        except AamError as e:
            self.events.error.emit(e)
            return
        self._push(self.clamp(pts), f"Copy points from {src.clip}:{src.index}")

    def delete_annotation(self) -> None:
        """Remove this frame's annotation (undoable)."""
        if self.key is None or not self.store.is_annotated(self.key):
            self.events.message.emit("This frame has no annotation to remove")
            return
        self._push(None, "Remove annotation")

    def undo(self) -> None:
        self._nudge = self._pass = None
        self.undo_stack.undo()

    def redo(self) -> None:
        self._nudge = self._pass = None
        self.undo_stack.redo()

    def _push(self, after, text, gesture=None, indices=()) -> None:
        key = self.key
        try:
            before = self.store.annotation(key)
        except AamError:
            before = None  # an unreadable file is replaced by the new points
        # The frame in the text: the History and "Undone: ..." name what changed where, also
        # when the undo is pressed in another step.
        cmd = SetPoints(self, key, before, after, f"{text} at {key.clip}:{key.index}", gesture=gesture,
                        indices=indices)
        if is_noop(cmd):
            self._load()
            self.events.points_changed.emit(False)
            return
        if gesture is None:
            self._nudge = None
        self.undo_stack.push(cmd)
        if after is not None:
            self.events.annotated.emit(key)

    def import_landmarks(self, subject: str, clip: str, path, *, frames=None, reference: bool = False,
                         check_checksum: bool = True):
        """Import a landmark file into a clip (``aamcore.steps.landmarks.import_landmarks``).

        Imported annotations are one undo step (:class:`SetMany`); reference landmarks are
        evaluation data, outside the editor's history.

        Returns
        -------
        aamcore.steps.landmarks.ImportedFrames

        Raises
        ------
        AamError
            The file's problem, naming it; nothing is changed then.
        """
        before = {}
        if not reference:
            # From disk, not the store's cache: another program may have annotated some of
            # these frames since (an undo must put those back, not delete them).
            try:
                wanted = set(parse_frames(frames, self.project.clip(subject, clip).n_frames, path=path))
            except AamError:
                wanted = set()  # the import below says what is wrong with the spec
            before = {i: self.project.annotation(subject, clip, i)
                      for i in self.project.annotated_indices(subject, clip) if i in wanted}
        done = import_landmarks(self.project, subject, clip, path, frames=frames, reference=reference,
                                check_checksum=check_checksum)
        if not reference and done.frames:
            after = {i: self.project.annotation(subject, clip, i) for i in done.frames}
            n = len(done.frames)
            text = f"Import {n} annotation{'s' if n != 1 else ''} from {Path(path).name} into {clip}"
            self.undo_stack.push(SetMany(self, subject, clip, {i: before.get(i) for i in done.frames}, after, text))
            self.events.imported.emit(subject, n)
        return done

    def apply_many(self, subject: str, clip: str, states: dict, write: bool = True) -> None:
        """Write many frames' states of one clip (``index -> points or None``) and show the
        current frame again if it is one of them (called by :class:`SetMany` only).

        ``write=False``: the files hold these states already (an import wrote them); only
        the store and the display follow."""
        for i, points in sorted(states.items()):
            key = FrameKey(subject, clip, int(i))
            try:
                if not write:
                    self.store.known(key, points is not None)
                elif points is None:
                    self.store.delete(key)
                else:
                    self.store.set(key, points)
            except (AamError, OSError) as e:
                self.events.error.emit(e if isinstance(e, AamError) else AamError(f"could not save {key}: {e}"))
                break
        if self.key is not None and (self.key.subject, self.key.clip) == (subject, clip) and self.key.index in states:
            self._load()
            self.events.points_changed.emit(False)

    def _apply(self, key, points, indices=()) -> None:
        """Write a command's state to disk and show it (called by commands only)."""
        saved = True
        try:
            if points is None:
                self.store.delete(key)
            else:
                self.store.set(key, points)
        except (AamError, OSError) as e:
            saved = False
            self.events.error.emit(e if isinstance(e, AamError) else AamError(f"could not save {key}: {e}"))
        if key != self.key:
            self.goto(key)  # undo shows the frame it changes
        else:
            self._load()  # show what is on disk, saved or not
            self.events.points_changed.emit(False)
        if saved:
            self.events.message.emit(f"Saved {key}" if points is not None else f"Removed the annotation of {key}")

    # ------------------------------------------------------------------ suggestions
    @property
    def can_suggest(self) -> bool:
        return self.suggester is not None

    def request_suggestion(self) -> None:
        """Ask aamcore for landmarks on this frame (detector mean shape, or the subject's AAM fit)."""
        if self.key is None:
            return
        if self.suggester is None:
            # A session made without one (a script, a test of the editing model alone).
            self.events.message.emit("This editor has no suggester: open the project in the main window to use S")
            return
        if self.busy_suggesting:
            # One suggestion at a time; this frame's follows the one in progress (which may
            # be for a frame the user has already left: moving quickly must not leave the
            # current frame without its prediction).
            self._suggest_next = True
            self.events.message.emit("A suggestion is being computed; this frame's follows")
            return
        self.busy_suggesting = True
        # Whether the user asked to replace an annotation: a frame annotated only while the
        # suggestion was computed (an import, another program, a drag) keeps its points.
        self._asked_annotated = (self.key, self.store.is_annotated(self.key))
        self.events.suggestion_busy.emit(True)
        self.events.message.emit(f"Suggesting landmarks for {self.key}...")
        self.suggester(self.key, self._suggestion_done)

    def _suggestion_done(self, key, result) -> None:
        self.busy_suggesting = False
        self.events.suggestion_busy.emit(False)
        if isinstance(result, BaseException):
            self._suggest_next = False
            err = result if isinstance(result, AamError) else AamError(f"suggestion for {key} failed: {result}")
            self.events.error.emit(err)
            return
        asked_on, was_annotated = self._asked_annotated
        if asked_on == FrameKey(*key) and not was_annotated and self.store.is_annotated(FrameKey(*key)):
            self.events.message.emit(f"Kept the annotation of {FrameKey(*key)} made while its suggestion "
                                     "was computed")
        else:
            self.apply_suggestion(key, result)
        # The frame now shown still needs its own: asked for with S while busy, or reached
        # (with predictions on) while another frame's suggestion was being computed.
        wanted, self._suggest_next = self._suggest_next, False
        here = self.key
        if here is not None and here != FrameKey(*key) and (
                wanted or (self.auto_predict and self.doc.kind == EMPTY and self.can_suggest)):
            self.request_suggestion()

    def apply_suggestion(self, key, suggestion) -> None:
        """Show a suggestion for frame ``key``.

        On an unannotated frame it is shown (not saved) until corrected or
        accepted; on an annotated frame the user asked to replace their points,
        so it is applied as one undoable edit.
        """
        key = FrameKey(*key)
        self.suggestions[key] = suggestion
        msg = f"Suggestion for {key}: {suggestion.kind}, confidence {float(suggestion.confidence):.2f}"
        if key != self.key:
            self.events.message.emit(msg + " (shown when you return to that frame)")
            return
        if self.store.is_annotated(key):
            # A hand annotation is never replaced without asking (issue 14): the
            # suggestion is kept, not shown, unless the user confirms.
            ask = f"Replace the annotation of {key.clip}:{key.index} by the suggestion ({suggestion.kind})?"
            if self.confirm is None:
                self.events.message.emit("Kept the annotation (the suggestion was not applied)")
                return

            def replace():
                if self.key == key:
                    self._push(self.clamp(suggestion.points), f"Apply suggestion ({suggestion.kind})")

            self.confirm(ask, replace)
        else:
            self._load()
            self.events.points_changed.emit(False)
        self.events.message.emit(msg)

    # ------------------------------------------------------------------ the model in the loop
    def set_suggested(self, frames) -> None:
        """Frames to annotate, as ``{"clip", "frame"}`` dicts of ``suggest_frames`` or keys."""
        subject = self.key.subject if self.key is not None else None
        out = []
        for f in frames:
            if isinstance(f, dict):
                out.append(FrameKey(subject, f["clip"], int(f["frame"])))
            else:
                out.append(FrameKey(*f))
        self.suggested = out

    def next_suggested(self) -> None:
        """Show the first suggested frame not annotated yet."""
        for k in self.suggested:
            if not self.store.is_annotated(k):
                self.goto(k)
                return
        self.events.message.emit("Every suggested frame is annotated: Suggest frames again, or check the worst")

    def tracks_changed(self) -> None:
        """A new track replaced the old ones: restart the worst-first pass."""
        self._checked = set()

    def next_to_check(self) -> None:
        """Jump to the worst-fitting (lost first, then by score) tracked frame not yet shown
        in this pass and not annotated (``aamcore.steps.landmarks.review_frames``)."""
        if self.key is None:
            return
        try:
            rows = review_frames(self.project, self.key.subject)
        except AamError as e:
            self.events.error.emit(e)
            return
        for r in rows:
            k = FrameKey(self.key.subject, r["clip"], r["frame"])
            if k in self._checked:
                continue
            self._checked.add(k)
            self.goto(k)
            what = "lost (no trusted fit)" if r["lost"] else f"fit score {r['score']:.2f}"
            self.events.message.emit(f"Worst tracked frame {k.clip}:{k.index}: {what}; correct it or Enter to accept")
            return
        if rows:
            self.events.message.emit("Every tracked frame was shown in this pass")
        else:
            self.events.message.emit("No tracked frame to check: annotate a few frames, the model rebuilds itself")

    # ------------------------------------------------------------------ view requests
    def request(self, name: str) -> None:
        """Ask the view to do something (fit, zoom, help overlay)."""
        self.events.request.emit(name)
