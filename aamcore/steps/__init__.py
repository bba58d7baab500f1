"""aamcore.steps."""
