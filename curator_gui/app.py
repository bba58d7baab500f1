"""Entry point: ``curator-gui [PROJECT]``."""

from __future__ import annotations

import argparse
import sys


def make_app(argv=None):
    """The QApplication (created once), with the app's names and a consistent style."""
    from PySide6.QtWidgets import QApplication

    from curator_gui.settings import APPLICATION, ORGANIZATION

    app = QApplication.instance()
    if app is None:
        app = QApplication(list(argv) if argv is not None else sys.argv[:1])
    app.setOrganizationName(ORGANIZATION)
    app.setApplicationName(APPLICATION)
    app.setApplicationDisplayName("AAM Curator")
    app.setStyle("Fusion")  # the same look on every platform (and offscreen)
    app.setPalette(dark_palette())
    return app


def dark_palette():
    """A dark palette: faces and coloured points read best on a dark surround (as in napari)."""
    from PySide6.QtGui import QColor, QPalette

    p = QPalette()
    R = QPalette.ColorRole
    base, window, text = QColor(30, 30, 32), QColor(44, 44, 48), QColor(230, 230, 235)
    for role, c in (
        (R.Window, window), (R.WindowText, text), (R.Base, base), (R.AlternateBase, QColor(38, 38, 42)),
        (R.ToolTipBase, QColor(250, 250, 250)), (R.ToolTipText, QColor(20, 20, 20)), (R.Text, text),
        (R.Button, QColor(58, 58, 62)), (R.ButtonText, text), (R.BrightText, QColor(255, 69, 58)),
        (R.Highlight, QColor(10, 132, 255)), (R.HighlightedText, QColor(255, 255, 255)),
        (R.PlaceholderText, QColor(142, 142, 147)), (R.Link, QColor(100, 170, 255)),
    ):
        p.setColor(role, c)
    for role in (R.WindowText, R.Text, R.ButtonText):
        p.setColor(QPalette.ColorGroup.Disabled, role, QColor(110, 110, 116))
    return p


def _missing_gui_packages() -> list:
    """The packages of the ``gui`` extra that cannot be imported."""
    import importlib.util

    return [name for name in ("PySide6", "pyqtgraph") if importlib.util.find_spec(name) is None]


def main(argv=None) -> int:
    """Run the GUI; an optional argument names a project folder to open."""
    ap = argparse.ArgumentParser(prog="curator-gui", description="The AAM curator: annotate, train, transfer.")
    ap.add_argument("project", nargs="?", help="project folder to open (e.g. projects/demo)")
    args = ap.parse_args(sys.argv[1:] if argv is None else argv)
    missing = _missing_gui_packages()
    if missing:
        # The core install is headless; Qt comes with the gui extra.
        sys.stderr.write(f"curator-gui: error: {', '.join(missing)} not installed; "
                         "install the desktop extra: pip install 'aam-curator[gui]'\n")
        return 2
    app = make_app()
    from curator_gui.crash import install_excepthook
    from curator_gui.main_window import MainWindow

    win = MainWindow()
    # After the window exists: the dialog of an uncaught exception is parented on it.
    install_excepthook(lambda: win)
    win.show()
    if args.project:
        win.open_project(args.project)
    rc = app.exec()
    win.close()  # saves the layout and waits for background work (harmless if already closed)
    return rc


if __name__ == "__main__":
    sys.exit(main())
