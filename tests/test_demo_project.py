"""The bundled demo project is what scripts/make_demo_project.py makes, byte for byte."""

import os
import subprocess
import sys

import repo_data
from aamcore.project.project import Project


def test_demo_project_contents(demo_project):
    p = Project.open(demo_project)
    assert p.source == "s1" and p.target == "s23"
    assert p.training_clips("s1") == sorted(["pripzn", "swwv9a", "lgbs8p", "bbaz5s", "swwj1a", "swiu6p"])
    assert p.unseen_clips("s1") == ["bbaf2n", "lrbr4n"]
    assert len(p.annotated_frames("s1")) == 6 * 15 and len(p.annotated_frames("s23")) == 2 * 38
    assert p.annotated_indices("s23", "priazn") == list(range(0, 75, 2))
    ref = p.reference_landmarks("s1", "bbaf2n")
    assert ref.shape == (75, 68, 2) and not (ref != ref).any()  # every frame has a reference


def _data_folder(root):
    """The ``--data`` folder the script reads, rebuilt from what the demo ships.

    ``grid/<subject>/<clip>.mpg`` link to the demo's clips (the script copies them into
    the new project, so links are enough), and ``landmarks/<subject>_<clip>.landmarks.json``
    hold the demo's reference landmarks in the format of the files the demo was made from
    (``repo_data.write_track_json``: same fields, the video's sha256, compact JSON).
    """
    for subject, clip in repo_data.demo_clips():
        video = root / "grid" / subject / f"{clip}.mpg"
        video.parent.mkdir(parents=True, exist_ok=True)
        os.symlink(repo_data.clip_path(subject, clip), video)
        repo_data.write_track_json(subject, clip, root / "landmarks" / f"{subject}_{clip}.landmarks.json")
    return root


def test_script_recreates_the_demo_project(demo_project, tmp_path):
    data, out = _data_folder(tmp_path / "data"), tmp_path / "demo"
    script = repo_data.ROOT / "scripts" / "make_demo_project.py"
    r = subprocess.run([sys.executable, str(script), "--data", str(data), "--out", str(out)],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    made = {p.relative_to(out): p.read_bytes() for p in sorted(out.rglob("*")) if p.is_file()}
    bundled = {p.relative_to(demo_project): p.read_bytes() for p in sorted(demo_project.rglob("*")) if p.is_file()}
    assert made.keys() == bundled.keys()
    assert [k for k in made if made[k] != bundled[k]] == []
