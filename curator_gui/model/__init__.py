"""Qt-free editor state: what the GUI shows and edits, as plain Python.

Nothing in this package imports Qt, so the editor's behaviour (navigation,
edits, undo, autosave) is tested without a window.
"""

from .commands import SetPoints, UndoStack
from .frames import FrameCache
from .session import EditorSession, LandmarkDocument
from .store import AnnotationStore, FrameKey

__all__ = [
    "AnnotationStore",
    "EditorSession",
    "FrameCache",
    "FrameKey",
    "LandmarkDocument",
    "SetPoints",
    "UndoStack",
]
