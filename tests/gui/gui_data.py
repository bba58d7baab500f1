"""Helpers of the GUI tests that write project files the way the library does."""

from __future__ import annotations

from aamcore.fitting.tracking import Track
from aamcore.project.store import save_track


def save_points_track(project, subject, clip, points, lost=None) -> Track:
    """Store a track that holds only landmarks (reference points standing in for a fit):
    what the editor shows, without the minutes of real tracking."""
    track = Track.from_points(points, lost)
    save_track(project, subject, clip, track)
    return track
