"""Step 4: build the models and learn the mappings (placeholder)."""

from .base import PlaceholderStep


class TrainStep(PlaceholderStep):
    key = "train"
    title = "Train"
    summary = "Build each subject's AAM, track the clips, and learn the mappings (theobald, ridge, sparse, gp)."
    cli = "aamcore build PROJECT; aamcore track PROJECT; aamcore train PROJECT"
