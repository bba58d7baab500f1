"""Fault injection (issue 15): ``aamcore run`` killed with SIGKILL at 10 seeded random moments.

A reduced demo project (three s1 clips, two of them annotated, and the s23 clip; the
annotations imported from the demo's reference landmarks) keeps one whole run near
17 s here.  The run is started and killed ten times in a row, each run starting from
what the previous kill left, at moments drawn from a seeded generator over the first
10 s (start-up, build, track, candidates, pairs, training; under load, less of it).  After every kill the
project opens (the open-time sweep runs), its annotations hash exactly as before, no
temporary file or staging folder is left, and the manifest still names every clip.
Then a last run, from the last killed state, finishes and exports both videos.
"""

from __future__ import annotations

import hashlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

import repo_data
from aamcore.io.atomic import is_temp_name
from aamcore.io.video.reader import probe
from aamcore.project.project import OLD_SUFFIX, STAGE_SUFFIX, Project
from aamcore.steps.landmarks import import_landmarks

SEED = 15
KILLS = 10
WINDOW = (0.3, 10.0)  # seconds after the start of `aamcore run`


def _env():
    return {**os.environ, "PYTHONPATH": os.pathsep.join([str(repo_data.ROOT), os.environ.get("PYTHONPATH", "")])}


def _annotations_digest(root: Path) -> str:
    """One sha256 over every annotation file's path and content."""
    h = hashlib.sha256()
    for p in sorted((root / "annotations").rglob("*")):
        if p.is_file():
            h.update(p.relative_to(root).as_posix().encode() + b"\0" + p.read_bytes())
    return h.hexdigest()


def _leftovers(root: Path) -> list:
    """Temporary files and staging folders anywhere in the project."""
    out = []
    for folder, dirs, files in os.walk(root):
        out += [Path(folder, d) for d in dirs if d.endswith((STAGE_SUFFIX, OLD_SUFFIX))]
        out += [Path(folder, f) for f in files if is_temp_name(f)]
    return out


def _small_project(root: Path, tmp: Path) -> Path:
    r = subprocess.run([sys.executable, "-m", "aamcore", "init", str(root),
                        "--source", "s1", *(str(repo_data.clip_path("s1", c)) for c in ("pripzn", "swwv9a", "bbaf2n")),
                        "--target", "s23", str(repo_data.clip_path("s23", "priazn"))],
                       capture_output=True, text=True, env=_env(), timeout=120)
    assert r.returncode == 0, r.stderr
    p = Project.open(root)
    for subject, clip, every in (("s1", "pripzn", 5), ("s1", "swwv9a", 5), ("s23", "priazn", 3)):
        marks = repo_data.write_track_json(subject, clip, tmp / f"{subject}_{clip}.json")
        import_landmarks(p, subject, clip, marks, frames=f"every:{every}")
    return root


def test_run_killed_at_ten_seeded_moments_loses_nothing_and_finishes(tmp_path):
    root = _small_project(tmp_path / "small", tmp_path)
    digest = _annotations_digest(root)
    clips = {s: sorted(v["clips"]) for s, v in json.loads((root / "project.json").read_text())["subjects"].items()}
    delays = np.random.default_rng(SEED).uniform(*WINDOW, size=KILLS)
    log = []
    for k, delay in enumerate(delays):
        errfile = tmp_path / f"run{k}.err"  # a file, not a pipe: a full pipe would stall the run
        with open(errfile, "w") as errout:
            proc = subprocess.Popen([sys.executable, "-m", "aamcore", "run", str(root)], env=_env(),
                                    stdout=subprocess.DEVNULL, stderr=errout)
        t0 = time.monotonic()
        try:
            proc.wait(timeout=delay)
            finished = True  # it finished before its moment came (a run near its end)
        except subprocess.TimeoutExpired:
            proc.send_signal(signal.SIGKILL)
            proc.wait()
            finished = False
        err = errfile.read_text()
        if finished:
            assert proc.returncode == 0, err
        phase = [ln for ln in err.splitlines() if ": done in " in ln]
        log.append((k, round(float(delay), 2), round(time.monotonic() - t0, 2), phase[-1] if phase else "", finished))
        project = Project.open(root)  # opens: the manifest is whole; the sweep runs
        assert {s: sorted(project.subject(s).clips) for s in project.subjects} == clips, log
        assert _annotations_digest(root) == digest, log
        assert _leftovers(root) == [], (log, _leftovers(root))
    print("kills (index, moment s, elapsed s, last step done, finished):", *log, sep="\n")
    # A re-run from the last killed state finishes, and exports both videos of the unseen clip.
    r = subprocess.run([sys.executable, "-m", "aamcore", "run", str(root), "--json"], capture_output=True,
                       text=True, env=_env(), timeout=600)
    assert r.returncode == 0, (log, r.stderr)
    videos = json.loads(r.stdout)["videos"]
    assert sorted(Path(v).name for v in videos) == ["bbaf2n_sparse.mp4", "bbaf2n_sparse_side-by-side.mp4"]
    for v in videos:
        assert probe(v).n_frames == 75
    assert _annotations_digest(root) == digest and _leftovers(root) == []
    assert sum(not f for *_, f in log) >= KILLS // 2, log  # most moments fell inside a run
