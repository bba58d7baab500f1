"""aamcore: Active Appearance Models for facial performance transfer (headless).

The library never imports Qt; the GUI (``curator_gui``) calls it.
"""

__version__ = "0.1.0"
