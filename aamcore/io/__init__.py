"""aamcore.io."""
