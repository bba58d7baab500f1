"""Test configuration: Qt offscreen, and the location of the real data."""

import os
from pathlib import Path

import pytest

# Set before any Qt application exists: GUI tests run without a screen.
os.environ.setdefault("QT_QPA_PLATFORM", "offscreen")

ROOT = Path(__file__).resolve().parents[1]
SHARED_DATA = Path(os.environ.get("AAM_SHARED_DATA", ROOT.parent / "shared" / "data"))
DEMO = ROOT / "projects" / "demo"


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """The real data folder (``../shared/data``); skips the test when absent."""
    if not SHARED_DATA.is_dir():
        pytest.skip(f"real data not found at {SHARED_DATA} (set AAM_SHARED_DATA)")
    return SHARED_DATA


@pytest.fixture(scope="session")
def demo_project() -> Path:
    """The bundled demo project (read-only: copy it before changing anything)."""
    if not (DEMO / "project.json").is_file():
        pytest.skip(f"demo project not found at {DEMO} (run scripts/make_demo_project.py)")
    return DEMO
