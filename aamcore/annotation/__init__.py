"""Landmarking with the model in the loop (issue 16): which frames to annotate, how to
predict a frame's points before the user corrects them, and which tracked frames to check
first.

- :mod:`aamcore.annotation.select`: diverse frames by farthest-point sampling or k-means on
  face-crop features (``suggest-frames``);
- :mod:`aamcore.annotation.predict`: points carried from an annotated frame by optical flow,
  and a subject-specific mean face placed on a detection;
- :mod:`aamcore.annotation.review`: worst-first order of tracked frames (lost, then by score).

An algorithm package: it imports ``model`` and ``fitting`` only (never ``steps``,
``project`` or ``cli``); the project logic is in :mod:`aamcore.steps.landmarks`.
"""
