"""aamcore.mapping."""
