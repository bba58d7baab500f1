"""Step 5: preview the transfer and export videos (placeholder)."""

from .base import PlaceholderStep


class ExportStep(PlaceholderStep):
    key = "export"
    title = "Preview and export"
    summary = "Preview a source clip transferred onto the target and export it as H.264 with the source audio."
    cli = "aamcore transfer PROJECT --clip CLIP --out FILE.mp4"
