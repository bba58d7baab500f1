"""aamcore never imports Qt: importing every module loads no Qt binding."""

import pkgutil
import subprocess
import sys

import aamcore

QT_MODULES = ("PySide6", "shiboken6", "pyqtgraph", "PyQt5", "PyQt6", "qtpy")


def test_every_aamcore_module_imports_without_qt():
    # __main__ runs the CLI when imported: it is the only module left out.
    names = [m.name for m in pkgutil.walk_packages(aamcore.__path__, "aamcore.") if m.name != "aamcore.__main__"]
    assert "aamcore.project.project" in names and "aamcore.cli.main" in names
    # A fresh interpreter: this test process may already hold Qt from GUI tests.
    code = (
        "import importlib, sys\n"
        f"for n in {names!r}: importlib.import_module(n)\n"
        f"print(','.join(m for m in {QT_MODULES!r} if m in sys.modules))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "", f"aamcore loaded Qt modules: {out.stdout.strip()}"
