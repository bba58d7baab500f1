"""aamcore.transfer."""
