"""Qt-free editor state: what the GUI shows and edits, as plain Python.

Nothing in this package imports Qt, so the editor's behaviour (navigation,
edits, undo, autosave) is tested without a window.
"""

from curator_gui.model.commands import SetPoints
from curator_gui.model.frames import FrameCache
from curator_gui.model.session import EditorSession, LandmarkDocument
from curator_gui.model.store import AnnotationStore, FrameKey

__all__ = [
    "AnnotationStore",
    "EditorSession",
    "FrameCache",
    "FrameKey",
    "LandmarkDocument",
    "SetPoints",
]
