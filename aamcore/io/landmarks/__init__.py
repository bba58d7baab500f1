"""aamcore.io.landmarks."""
