"""The bundled demo project is what scripts/make_demo_project.py makes, byte for byte."""

import subprocess
import sys

from pathlib import Path

from aamcore.project import Project

ROOT = Path(__file__).resolve().parents[1]
DEMO = ROOT / "projects" / "demo"


def test_demo_project_contents(demo_project):
    p = Project.open(demo_project)
    assert p.source == "s1" and p.target == "s23"
    assert p.training_clips("s1") == sorted(["pripzn", "swwv9a", "lgbs8p", "bbaz5s", "swwj1a", "swiu6p"])
    assert p.unseen_clips("s1") == ["bbaf2n", "lrbr4n"]
    assert len(p.annotated_frames("s1")) == 6 * 15 and len(p.annotated_frames("s23")) == 2 * 38
    assert p.annotated_indices("s23", "priazn") == list(range(0, 75, 2))
    ref = p.reference_landmarks("s1", "bbaf2n")
    assert ref.shape == (75, 68, 2) and not (ref != ref).any()  # every frame has a reference


def test_script_recreates_the_demo_project(shared_data, tmp_path):
    out = tmp_path / "demo"
    subprocess.run(
        [sys.executable, str(ROOT / "scripts" / "make_demo_project.py"), "--data", str(shared_data), "--out", str(out)],
        check=True, capture_output=True,
    )
    made = {p.relative_to(out): p.read_bytes() for p in sorted(out.rglob("*")) if p.is_file()}
    bundled = {p.relative_to(DEMO): p.read_bytes() for p in sorted(DEMO.rglob("*")) if p.is_file()}
    assert made.keys() == bundled.keys()
    assert [k for k in made if made[k] != bundled[k]] == []
