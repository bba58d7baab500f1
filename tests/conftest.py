"""Test configuration: Qt offscreen, and the repository's own data (``tests/repo_data.py``)."""

import os
from pathlib import Path

import pytest

import repo_data

# Set before any Qt application exists: GUI tests run without a screen.
os.environ.setdefault("QT_QPA_PLATFORM", "offscreen")


@pytest.fixture(scope="session")
def demo_project() -> Path:
    """The bundled demo project, READ-ONLY: a test that changes a project uses ``demo_copy``."""
    return repo_data.demo_project()


@pytest.fixture
def demo_copy(tmp_path) -> Path:
    """This test's own writable copy of the demo project (videos linked)."""
    return repo_data.copy_project(repo_data.demo_project(), tmp_path / "demo")
