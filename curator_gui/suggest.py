"""The one library call behind "suggest": ``aamcore.steps.run.suggest_landmarks``.

Imported lazily and guarded, so the GUI runs (with the action disabled) while
the library does not provide it.
"""

from __future__ import annotations


def suggest_function():
    """``aamcore.steps.run.suggest_landmarks``, or None when the library lacks it."""
    try:
        from aamcore.steps.run import suggest_landmarks
    except ImportError:  # no suggestions; any other error in the import is a bug and shows
        return None
    return suggest_landmarks
