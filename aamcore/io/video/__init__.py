"""aamcore.io.video."""
