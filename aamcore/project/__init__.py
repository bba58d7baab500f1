"""aamcore.project."""
