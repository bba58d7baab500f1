"""The workflow steps, one widget class per module (see :mod:`.base` to add one)."""

from curator_gui.steps.base import StepWidget
from curator_gui.steps.correspondence_step import CorrespondenceStep
from curator_gui.steps.landmarks import LandmarksStep
from curator_gui.steps.preview_step import PreviewStep
from curator_gui.steps.reference_step import ReferenceStep
from curator_gui.steps.train_step import TrainStep

#: The steps in workflow order; the window numbers them 1, 2, 3...
STEP_CLASSES = [LandmarksStep, ReferenceStep, CorrespondenceStep, TrainStep, PreviewStep]

__all__ = ["STEP_CLASSES", "StepWidget"]
