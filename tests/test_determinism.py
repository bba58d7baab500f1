"""Results do not depend on the process: two runs under two hash seeds agree exactly.

Python salts ``hash()`` of strings per process (``PYTHONHASHSEED``), so anything
derived from it (cross-validation folds, set order) changes from run to run.  Here
``aamcore run`` and ``aamcore evaluate --json`` run on two fresh copies of the
bundled demo in two processes with different hash seeds, and everything they store
or print must be identical: the mapping files byte for byte (with the lambdas that
cross-validation chose), the pairs, the tracks, the evaluation apart from its
wall-clock fields, and every decoded frame of every exported video.

The two pipelines run at the same time (one per core) so that the file costs one
``run`` plus one ``evaluate`` of wall time, not two of each; ``test_training_*``
and ``test_evaluate_*`` share them.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

DEMO = Path(__file__).resolve().parents[1] / "projects" / "demo"
#: Two hash seeds under which the old ``hash((clip, index))`` fold codes gave
#: different lambdas on the demo (checked before the fix).
SEEDS = (0, 5)
#: Folders the pipeline writes: a copy of the demo starts without them.
GENERATED = ("models", "tracks", "correspondence", "mappings", "exports")
#: The fields of ``evaluate --json`` that measure wall-clock speed, and only they:
#: they differ between any two runs and are left out of the comparison.
TIMING_FIELDS = (
    ("subjects", "s1", "fit", "fps"),       # tracking speed, stored in each track file
    ("subjects", "s23", "fit", "fps"),
    ("transfer_fps",),                      # a timed transfer of the first unseen clip
)
#: The array of each track file that holds the tracking speed (frames per second).
TRACK_TIMING_ARRAYS = ("fps",)


def _run(args, cwd, seed):
    env = dict(os.environ, PYTHONHASHSEED=str(seed))
    return subprocess.Popen([sys.executable, "-m", "aamcore", *args], cwd=cwd, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _wait_all(procs, what, timeout=600):
    outs = []
    for p in procs:
        out, err = p.communicate(timeout=timeout)
        assert p.returncode == 0, f"{what} failed (exit {p.returncode}):\n{err[-3000:]}"
        outs.append(out)
    return outs


@pytest.fixture(scope="module")
def two_runs(tmp_path_factory):
    """Two demo copies after ``aamcore run`` and their ``evaluate --json`` objects,
    each made in its own process under its own hash seed."""
    if not (DEMO / "project.json").is_file():
        pytest.fail(f"the demo project is missing at {DEMO}")
    base = tmp_path_factory.mktemp("determinism")
    roots = []
    for seed in SEEDS:
        root = base / f"seed{seed}"
        shutil.copytree(DEMO, root, ignore=lambda d, names: [n for n in names if n in GENERATED]
                        if Path(d) == DEMO else [])
        roots.append(root)
    # The working folder is outside the repo: the runs use nothing but the project.
    _wait_all([_run(["run", str(r)], base, s) for r, s in zip(roots, SEEDS, strict=True)], "aamcore run")
    outs = _wait_all([_run(["evaluate", str(r), "--json"], base, s) for r, s in zip(roots, SEEDS, strict=True)],
                     "aamcore evaluate")
    return roots, [json.loads(o) for o in outs]


def _npz(path):
    with np.load(path, allow_pickle=False) as z:
        return {k: z[k] for k in z.files}


def _assert_same_arrays(a, b, where, skip=()):
    assert sorted(a) == sorted(b), f"{where}: different members"
    for k in a:
        if k in skip:
            continue
        assert a[k].dtype == b[k].dtype and a[k].shape == b[k].shape, f"{where}: {k} differs in type or shape"
        assert np.array_equal(a[k], b[k], equal_nan=a[k].dtype.kind == "f"), f"{where}: {k} differs"


def _files(root, folder, pattern):
    found = sorted(p.relative_to(root) for p in (root / folder).rglob(pattern))
    assert found, f"{root / folder}: no {pattern} files"
    return found


# ---------------------------------------------------------------------------- training
def test_training_gives_identical_mapping_files_and_lambdas(two_runs):
    (a, b), _ = two_runs
    names = _files(a, "mappings", "*.npz")
    assert names == _files(b, "mappings", "*.npz")
    assert {n.stem for n in names} >= {"theobald", "ridge", "sparse", "gp"}
    for rel in names:
        # npz files are written reproducibly (fixed member dates), so equal arrays
        # mean equal bytes; the byte check also covers member order and dtypes.
        assert (a / rel).read_bytes() == (b / rel).read_bytes(), f"{rel} differs between the hash seeds"
    # The cross-validated lambdas, named: they are what hash-salted folds moved.
    for method in ("ridge", "sparse"):
        za, zb = _npz(a / "mappings" / f"{method}.npz"), _npz(b / "mappings" / f"{method}.npz")
        for part in ("upper", "lower", "texture"):
            la, lb = float(za[f"{part}.lambda_"]), float(zb[f"{part}.lambda_"])
            assert np.isfinite(la) and la > 0, f"{method} {part}: no cross-validated lambda stored"
            assert la == lb, f"{method} {part}: lambda {la} vs {lb} under PYTHONHASHSEED {SEEDS}"


def test_training_inputs_are_identical(two_runs):
    """Pairs, models and tracks (the inputs of training) agree too, so a difference
    above is the training's own, not carried in from an earlier step."""
    (a, b), _ = two_runs
    for rel in ("correspondence/pairs.json",):
        assert (a / rel).read_bytes() == (b / rel).read_bytes(), f"{rel} differs"
    for rel in _files(a, "models", "*.npz"):
        assert (a / rel).read_bytes() == (b / rel).read_bytes(), f"{rel} differs"
    tracks = _files(a, "tracks", "*.npz")
    assert tracks == _files(b, "tracks", "*.npz")
    for rel in tracks:
        ta, tb = _npz(a / rel), _npz(b / rel)
        for k in TRACK_TIMING_ARRAYS:
            assert k in ta and np.all(ta[k] > 0), f"{rel}: no timing array {k!r} (update TRACK_TIMING_ARRAYS)"
        _assert_same_arrays(ta, tb, str(rel), skip=TRACK_TIMING_ARRAYS)


# ---------------------------------------------------------------------------- run + evaluate
def _without_timing(obj):
    obj = json.loads(json.dumps(obj))
    for path in TIMING_FIELDS:
        node = obj
        for key in path[:-1]:
            node = node[key]
        value = node.pop(path[-1])  # KeyError: the field moved; update TIMING_FIELDS
        assert isinstance(value, (int, float)) and value > 0, f"{'.'.join(path)} = {value!r} is not a speed"
    return obj


def test_evaluate_json_is_identical_apart_from_timing(two_runs):
    _, (ea, eb) = two_runs
    assert ea["mapping"] and ea["dynamics"], "evaluate reported no mapping or dynamics measures"
    assert _without_timing(ea) == _without_timing(eb)


def _frames(path):
    import av

    with av.open(str(path)) as c:
        return np.stack([f.to_ndarray(format="rgb24") for f in c.decode(video=0)])


def test_exported_videos_have_identical_frames(two_runs):
    (a, b), _ = two_runs
    videos = _files(a, "exports", "*.mp4")
    assert videos == _files(b, "exports", "*.mp4")
    assert len(videos) >= 2  # the dubbed video and the side-by-side one per unseen clip
    for rel in videos:
        fa, fb = _frames(a / rel), _frames(b / rel)
        assert fa.shape == fb.shape and len(fa) > 0, f"{rel}: {fa.shape} vs {fb.shape}"
        diff = np.flatnonzero((fa != fb).any(axis=(1, 2, 3)))
        assert not len(diff), f"{rel}: {len(diff)} of {len(fa)} decoded frames differ (first {diff[:1]})"


# ---------------------------------------------------------------------------- group codes
def test_frame_groups_follow_the_ids_not_the_process():
    """Codes are dense, equal for equal frames, and ordered like the sorted ids
    (so GroupKFold, which breaks ties by code, folds alike in every process)."""
    from aamcore.mapping.base import frame_groups

    ids = [("priazn", 30), ("lrwp9a", 2), ("priazn", 4), ("lrwp9a", 2), ("priazn", 30), ("a", 70)]
    codes = frame_groups(ids)
    assert codes.tolist() == [3, 1, 2, 1, 3, 0]
    assert frame_groups([]).shape == (0,)
