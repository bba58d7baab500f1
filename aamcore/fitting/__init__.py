"""aamcore.fitting."""
