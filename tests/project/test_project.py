"""The project folder: create, open, annotations, atomic saves, schema versions."""

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

import repo_data
from aamcore.errors import ProjectError
from aamcore.project.project import SCHEMA_VERSION, Project, parse_frame_id


@pytest.fixture()
def small_project(tmp_path):
    clip = repo_data.clip_path
    return Project.create(
        tmp_path / "p",
        source=("s1", [clip("s1", "pripzn"), clip("s1", "bbaf2n")]),
        target=("s23", [clip("s23", "priazn")]),
    )


def _ref_points(subject, clip, index):
    """One frame's reference landmarks (a writable copy)."""
    return repo_data.reference(subject, clip)[index].copy()


def test_create_probes_and_copies_clips(small_project):
    p = Project.open(small_project.root)
    assert p.source == "s1" and p.target == "s23"
    c = p.clip("s1", "pripzn")
    assert (c.n_frames, c.fps, c.width, c.height, c.has_audio) == (75, 25.0, 360, 288, True)
    assert p.clip_path("s1", "pripzn").stat().st_size > 10_000
    assert json.loads((p.root / "project.json").read_text())["schema_version"] == SCHEMA_VERSION


def test_annotation_round_trip_as_pts(small_project):
    pts = _ref_points("s1", "pripzn", 10)
    path = small_project.set_annotation("s1", "pripzn", 10, pts)
    assert path.name == "00010.pts"
    # 1-based on disk, as other tools read it
    first = path.read_text().splitlines()[3].split()
    assert float(first[0]) == pytest.approx(pts[0, 0] + 1)
    again = Project.open(small_project.root)
    assert again.annotated_indices("s1", "pripzn") == [10]
    np.testing.assert_allclose(again.annotation("s1", "pripzn", 10), pts, atol=1e-6)
    assert again.training_clips("s1") == ["pripzn"] and again.unseen_clips("s1") == ["bbaf2n"]


def test_bad_frame_and_names_are_clear(small_project):
    pts = _ref_points("s1", "pripzn", 0)
    with pytest.raises(ProjectError, match="frame 75 out of range"):
        small_project.set_annotation("s1", "pripzn", 75, pts)
    with pytest.raises(ProjectError, match="no clip 'nope'"):
        small_project.clip("s1", "nope")
    with pytest.raises(ProjectError, match="no subject 'bob'"):
        small_project.subject("bob")
    assert parse_frame_id("pripzn:12") == ("pripzn", 12)


def test_reference_landmarks_kept_apart(small_project):
    pts = _ref_points("s1", "pripzn", 3)
    small_project.set_reference_landmarks("s1", "pripzn", [3], pts[None])
    ref = small_project.reference_landmarks("s1", "pripzn")
    assert ref.shape == (75, 68, 2)
    np.testing.assert_allclose(ref[3], pts)
    assert np.isnan(ref[4]).all()
    assert small_project.annotated_indices("s1", "pripzn") == []


def test_newer_schema_is_refused(small_project):
    m = small_project.root / "project.json"
    data = json.loads(m.read_text())
    data["schema_version"] = SCHEMA_VERSION + 1
    m.write_text(json.dumps(data))
    with pytest.raises(ProjectError, match="newer aamcore"):
        Project.open(small_project.root)


def test_version_0_manifest_is_migrated(small_project):
    m = small_project.root / "project.json"
    new = json.loads(m.read_text())
    old = {
        "version": 0,
        "subjects": [
            {"name": n, "role": s["role"], "clips": [{"name": c, **v} for c, v in s["clips"].items()]}
            for n, s in new["subjects"].items()
        ],
    }
    m.write_text(json.dumps(old))
    p = Project.open(small_project.root)
    assert p.source == "s1" and p.clip("s23", "priazn").n_frames == 75
    p.save()
    assert json.loads(m.read_text())["schema_version"] == SCHEMA_VERSION


def test_broken_manifest_names_the_file(small_project):
    m = small_project.root / "project.json"
    m.write_text('{"schema_version": 1, "subj')
    with pytest.raises(Exception, match="project.json"):
        Project.open(small_project.root)


_WRITER = r"""
import sys, numpy as np
from aamcore.project.project import Project
p = Project.open(sys.argv[1])
pts = np.load(sys.argv[2])
k = p.settings.get("counter", 0)
print("ready", flush=True)
while True:
    k += 1
    p.settings["counter"] = k
    p.settings["payload"] = "x" * (1000 + 5000 * (k % 2))   # sizes alternate: a torn write would show
    p.save()
    p.set_annotation("s1", "pripzn", 5, pts + (k % 7))
"""


def test_killed_writer_never_leaves_a_broken_project(small_project, tmp_path):
    pts = _ref_points("s1", "pripzn", 5)
    np.save(tmp_path / "pts.npy", pts)
    small_project.set_annotation("s1", "pripzn", 5, pts)
    rng = np.random.default_rng(0)
    counters = []
    for _ in range(25):
        proc = subprocess.Popen(
            [sys.executable, "-c", _WRITER, str(small_project.root), str(tmp_path / "pts.npy")],
            stdout=subprocess.PIPE, text=True,
        )
        assert proc.stdout.readline().strip() == "ready"
        time.sleep(rng.uniform(0.005, 0.15))
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
        p = Project.open(small_project.root)  # must always open
        counters.append(p.settings.get("counter", 0))
        assert len(p.settings.get("payload", "x" * 1000)) in (1000, 6000)
        got = p.annotation("s1", "pripzn", 5)
        shift = got[0, 0] - pts[0, 0]
        assert shift == pytest.approx(round(shift), abs=1e-6) and 0 <= round(shift) < 7
    # each writer went on from the last saved state, and was killed at many points
    assert counters == sorted(counters) and len(set(counters)) > 10
