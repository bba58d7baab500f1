"""aamcore.model."""
