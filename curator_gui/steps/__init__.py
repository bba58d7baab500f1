"""The workflow steps, one widget class per module (see :mod:`.base` to add one)."""

from .base import PlaceholderStep, StepWidget
from .correspondence_step import CorrespondenceStep
from .landmarks import LandmarksStep
from .preview_step import PreviewStep
from .reference_step import ReferenceStep
from .train_step import TrainStep

#: The steps in workflow order; the window numbers them 1, 2, 3...
STEP_CLASSES = [LandmarksStep, ReferenceStep, CorrespondenceStep, TrainStep, PreviewStep]

__all__ = ["STEP_CLASSES", "PlaceholderStep", "StepWidget"]
