"""Step 2: choose each subject's reference frame (placeholder)."""

from .base import PlaceholderStep


class ReferenceStep(PlaceholderStep):
    key = "reference"
    title = "Reference"
    summary = "Pick one frame per subject showing the same expression (open mouth); the tool suggests one."
    cli = "aamcore reference PROJECT --subject NAME [--frame CLIP:INDEX]"
