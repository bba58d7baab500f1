"""aamcore.correspondence."""
