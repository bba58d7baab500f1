"""aamcore.cli."""
