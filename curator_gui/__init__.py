"""curator_gui: the desktop curator on top of :mod:`aamcore`.

Layers (napari is the model):

- :mod:`curator_gui.model` knows nothing of Qt: the annotation store over a
  :class:`aamcore.project.project.Project`, the editor session (current frame, points,
  selection), undo commands, and a thread-safe frame cache.
- :mod:`curator_gui.keymap` holds every key binding as a plain function of the
  session, so bindings are tested without a window.
- The Qt widgets (``main_window``, ``editor_view``, ``browser``, ``steps``...)
  draw the model and turn user gestures into session calls.

No algorithm lives here: fitting, detection and I/O are ``aamcore`` calls.
"""

__all__ = ["__version__"]
__version__ = "0.1.0"
