"""The workflow steps, one widget class per module (see :mod:`.base` to add one)."""

from .base import PlaceholderStep, StepWidget
from .correspondences import CorrespondencesStep
from .export import ExportStep
from .landmarks import LandmarksStep
from .reference import ReferenceStep
from .train import TrainStep

#: The steps in workflow order; the window numbers them 1, 2, 3...
STEP_CLASSES = [LandmarksStep, ReferenceStep, CorrespondencesStep, TrainStep, ExportStep]

__all__ = ["STEP_CLASSES", "PlaceholderStep", "StepWidget"]
