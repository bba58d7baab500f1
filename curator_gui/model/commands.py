"""Undo commands of the landmark editor, as plain Python.

Every edit is one :class:`SetPoints`: the whole 68-point annotation of one frame
before and after.  68 x 2 floats is tiny, so storing full states keeps undo
trivially correct (and unlimited) whatever the edit was: a drag, a group move,
a copy, an accepted suggestion or a removed annotation.

``redo`` and ``undo`` write through the session's store, i.e. through
``Project.set_annotation`` (atomic): undo and redo are autosaved like any edit.

The GUI's one undo stack is a ``QUndoStack`` (``curator_gui.undo.QtUndoStack``),
which wraps each command in a ``QUndoCommand``; the commands stay free of Qt.
"""

from __future__ import annotations

import itertools

import numpy as np

#: Commands that may merge share this id (QUndoCommand.id semantics: -1 = never).
MERGE_NUDGE = 1

_gesture_ids = itertools.count(1)


def new_gesture() -> int:
    """A fresh id for one continuous user gesture (e.g. a run of arrow-key nudges)."""
    return next(_gesture_ids)


class SetPoints:
    """Set (or remove) the annotation of one frame.

    Parameters
    ----------
    session : EditorSession
        Applies the change (store write, then redisplay).
    key : FrameKey
        The frame changed.
    before, after : ndarray (68, 2) or None
        The annotation before and after; None means "no annotation" (undoing the
        promotion of a tracked frame or a suggestion removes the file again).
    text : str
        What the Edit menu says ("Move point 37", "Accept suggestion"...).
    gesture : int, optional
        Commands of the same gesture on the same frame and points merge into one
        undo step (arrow-key nudges); None never merges.
    indices : tuple of int
        The points the edit moved (for merging and for the selection on undo).
    """

    def __init__(self, session, key, before, after, text, gesture=None, indices=()):
        self.session = session
        self.key = key
        self.before = None if before is None else np.array(before, dtype=float)
        self.after = None if after is None else np.array(after, dtype=float)
        self.text = text
        self.gesture = gesture
        self.indices = tuple(int(i) for i in indices)

    def redo(self) -> None:
        self.session._apply(self.key, self.after, self.indices)

    def undo(self) -> None:
        self.session._apply(self.key, self.before, self.indices)

    def id(self) -> int:
        return MERGE_NUDGE if self.gesture is not None else -1

    def merge_with(self, other: SetPoints) -> bool:
        """Absorb ``other`` (the newer command) if it continues the same gesture."""
        if (
            self.gesture is None
            or other.gesture != self.gesture
            or other.key != self.key
            or other.indices != self.indices
        ):
            return False
        self.after = other.after
        return True


class SetMany:
    """Set (or remove) the annotations of many frames of one clip as one undo step: an
    imported landmark file.

    Parameters
    ----------
    session : EditorSession
        Applies the change (:meth:`EditorSession.apply_many`).
    subject, clip : str
    before, after : dict of int to ndarray (68, 2) or None
        Each frame's annotation before and after (None: none).
    text : str
        What the Edit menu says ("Import 23 annotations from d3.json into d3").
    done : bool
        The change is on disk already (the import wrote it, all frames or none): the
        first redo, which the undo stack runs on push, only shows it.
    """

    def __init__(self, session, subject, clip, before: dict, after: dict, text: str, done: bool = True):
        self.session, self.subject, self.clip = session, subject, clip
        self.before = {int(i): None if p is None else np.array(p, dtype=float) for i, p in before.items()}
        self.after = {int(i): None if p is None else np.array(p, dtype=float) for i, p in after.items()}
        self.text = text
        self._done = done

    def redo(self) -> None:
        self.session.apply_many(self.subject, self.clip, self.after, write=not self._done)
        self._done = False

    def undo(self) -> None:
        self.session.apply_many(self.subject, self.clip, self.before)

    def id(self) -> int:
        return -1

    def merge_with(self, other) -> bool:
        return False


def is_noop(cmd: SetPoints) -> bool:
    """Whether a command changes nothing (a click without a drag)."""
    if cmd.before is None or cmd.after is None:
        return cmd.before is None and cmd.after is None
    return bool(np.array_equal(cmd.before, cmd.after))


class ChangePairs:
    """Change some accepted correspondence pairs (accept, accept many, remove, clear) as one undo step.

    ``aamcore``'s :class:`~aamcore.correspondence.pairs.PairSet` is plain data; the
    history is these commands on the window's one undo stack.  Each records, per
    source frame it touches, the pair before and after (None: unpaired).

    Parameters
    ----------
    pairs : PairSet
        The pairs on screen (changed in place).
    changes : list of (source, before, after)
        ``before`` / ``after``: :class:`~aamcore.correspondence.pairs.Pair` or None.
    text : str
        The History line (and the Undo button's tooltip).
    applied : callable
        ``applied(sources, text)`` after every redo / undo: saves the pairs and redraws.
    """

    def __init__(self, pairs, changes, text: str, applied):
        self.pairs, self.changes, self.text, self.applied = pairs, list(changes), text, applied

    def _set(self, side: int) -> None:
        for change in self.changes:
            self.pairs.restore(change[0], change[side])
        self.applied([c[0] for c in self.changes], self.text)

    def redo(self) -> None:
        self._set(2)

    def undo(self) -> None:
        self._set(1)

    def id(self) -> int:
        return -1

    def merge_with(self, other) -> bool:
        return False
