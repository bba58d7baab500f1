"""Step 3: review SSIM-ranked correspondence candidates (placeholder)."""

from .base import PlaceholderStep


class CorrespondencesStep(PlaceholderStep):
    key = "correspondences"
    title = "Correspondences"
    summary = "Accept at most one target frame per source frame among the SSIM-ranked candidates (or accept automatically)."
    cli = "aamcore candidates PROJECT; aamcore accept PROJECT --auto"
