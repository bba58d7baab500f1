"""``aamcore batch`` on Dask (issue 18): jobs, resume, failures, a killed worker.

Every test works on its own copy of one trained demo project (models and the
ridge and sparse mappings, no tracks: the batch tracks what its jobs need).
The API tests share one local cluster of 2 worker processes; the CLI tests
start their own, as a user's command does.
"""

import json
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from aamcore.errors import AamError
from aamcore.io.video.reader import probe
from aamcore.project.project import Project
from aamcore.project.store import load_pairs, save_pairs
from aamcore.steps import batch
from aamcore.steps.correspondence import auto_accept, candidates, suggest_reference
from aamcore.steps.mappings import train
from aamcore.steps.models import build_subject

UNSEEN = ["bbaf2n", "lrbr4n"]
METHODS = ["ridge", "sparse"]


def aamcore(*args):
    return subprocess.run([sys.executable, "-m", "aamcore", *map(str, args)], capture_output=True, text=True,
                          timeout=600)


@pytest.fixture(scope="session")
def trained(demo_project, tmp_path_factory) -> Path:
    """A trained copy of the demo (ridge and sparse only, no tracks); read-only."""
    root = tmp_path_factory.mktemp("batch") / "trained"
    shutil.copytree(demo_project, root)
    p = Project.open(root)
    for s in (p.source, p.target):
        build_subject(p, s)
        if p.reference_frame(s) is None:
            p.set_reference_frame(s, suggest_reference(p, s))
    candidates(p, p.settings.get("delta"), p.settings.get("top_k", 5))
    auto_accept(p, p.settings.get("auto_pairs", 100))
    train(p, METHODS)
    return root


@pytest.fixture()
def proj(trained, tmp_path) -> Project:
    root = tmp_path / "p"
    shutil.copytree(trained, root)
    return Project.open(root)


@pytest.fixture(scope="session")
def client():
    """One local cluster of 2 worker processes for the API tests."""
    from distributed import Client

    with batch.local_cluster(2, dashboard=False) as cluster, Client(cluster) as c:
        yield c


def temps(root: Path) -> list:
    return sorted((root / "exports").glob(".*.tmp"))


def check_video(path: Path, frames=75, fps=25.0):
    info = probe(path)
    assert info.n_frames == frames and abs(info.fps - fps) < 1e-6 and info.has_audio, (path, info)


# ---------------------------------------------------------------------------- planning (no cluster)
def test_default_plan_is_unseen_clips_onto_first_target_clip(proj):
    jobs = batch.plan_jobs(proj)
    first = proj.clip_names(proj.target)[0]
    assert [(j.clip, j.onto, j.method) for j in jobs] == [(c, first, "sparse") for c in UNSEEN]
    assert jobs[0].out == f"exports/bbaf2n_sparse_on_{first}.mp4"
    jobs = batch.plan_jobs(proj, "bbaf2n", "all", "all", "side-by-side")
    assert len(jobs) == len(proj.clip_names(proj.target)) * len(METHODS)
    assert all(j.out.endswith("_side-by-side.mp4") for j in jobs)
    with pytest.raises(AamError, match="nosuch"):
        batch.plan_jobs(proj, "nosuch")
    with pytest.raises(AamError, match="unknown method"):
        batch.plan_jobs(proj, methods="ridge,nosuch")


def test_plan_files_toml_and_json(proj, tmp_path):
    toml = tmp_path / "plan.toml"
    toml.write_text('[defaults]\nmethod = "ridge"\n\n[[job]]\nclip = "bbaf2n"\n\n'
                    '[[job]]\nclip = "lrbr4n"\nmethod = "sparse"\nlayout = "side-by-side"\nout = "exports/x.mp4"\n')
    jobs = batch.load_plan(proj, toml)
    assert [(j.clip, j.method, j.layout, j.out, j.id) for j in jobs] == [
        ("bbaf2n", "ridge", "target", f"exports/bbaf2n_ridge_on_{proj.clip_names(proj.target)[0]}.mp4",
         f"bbaf2n_ridge_on_{proj.clip_names(proj.target)[0]}"),
        ("lrbr4n", "sparse", "side-by-side", "exports/x.mp4", "x")]
    js = tmp_path / "plan.json"
    js.write_text(json.dumps([{"clip": "bbaf2n", "method": "sparse"}]))
    assert [j.method for j in batch.load_plan(proj, js)] == ["sparse"]
    js.write_text(json.dumps({"jobs": [{"clip": "bbaf2n", "colour": "red"}]}))
    with pytest.raises(AamError, match=r"plan.json: job 1: unknown key 'colour'"):
        batch.load_plan(proj, js)
    toml.write_text("[[job]\n")
    with pytest.raises(AamError, match="plan.toml: not a valid TOML plan"):
        batch.load_plan(proj, toml)


# ---------------------------------------------------------------------------- the command
def test_cli_two_clips_two_methods_make_four_videos(proj):
    from aamcore.project import lock

    cmd = [sys.executable, "-m", "aamcore", "batch", str(proj.root), "--clips", ",".join(UNSEEN),
           "--methods", ",".join(METHODS), "--workers", "2", "--json"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    # While its jobs run (it holds the work lock), the editor can still save: the batch
    # leaves the write lock free.
    saved, deadline = False, time.monotonic() + 300
    while not saved and proc.poll() is None and time.monotonic() < deadline:
        if not lock.sweep_allowed(proj.root):
            with Project.open(proj.root).writing("annotate", timeout=10):
                saved = proc.poll() is None
        time.sleep(0.05)
    stdout, stderr = proc.communicate(timeout=600)
    r = subprocess.CompletedProcess(cmd, proc.returncode, stdout, stderr)
    assert saved, "no save got the write lock while the batch ran"
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert out["done"] == 4 and out["failed"] == [] and out["workers"] == 2
    assert "batch [" in r.stderr  # the progress bar
    for row in out["jobs"]:
        assert row["status"] == "done" and row["frames"] == 75 and row["fps"] == 25.0
        check_video(proj.root / row["output"])
    table = json.loads((proj.root / "exports" / "batch.json").read_text())["jobs"]
    scene = proj.clip_names(proj.target)[0]
    assert {t["job"] for t in table} == {f"{c}_{m}_on_{scene}" for c in UNSEEN for m in METHODS}
    csv = (proj.root / "exports" / "batch.csv").read_text().splitlines()
    assert len(csv) == 5
    assert csv[0].startswith("job,clip,onto,method,layout,output,frames,fps,seconds,cpu_seconds,status,error")
    assert temps(proj.root) == []


def test_cli_corrupt_clip_fails_its_own_job(proj, tmp_path):
    shutil.copy(proj.clip_path(proj.source, "bbaf2n"), tmp_path / "broken.mpg")
    proj.add_clips(proj.source, [tmp_path / "broken.mpg"])
    proj.clip_path(proj.source, "broken").write_bytes(b"\x00not a video" * 1000)
    plan = tmp_path / "plan.toml"
    plan.write_text('[[job]]\nclip = "bbaf2n"\n\n[[job]]\nclip = "broken"\n\n[[job]]\nclip = "lrbr4n"\n')
    r = aamcore("batch", proj.root, "--plan", plan, "--workers", "2")
    assert r.returncode == 1, r.stderr
    first = proj.clip_names(proj.target)[0]
    assert f"1 of 3 jobs failed: broken_sparse_on_{first}" in r.stderr.splitlines()[-1]
    rows = {t["job"]: t for t in json.loads((proj.root / "exports" / "batch.json").read_text())["jobs"]}
    bad = rows.pop(f"broken_sparse_on_{first}")
    assert bad["status"] == "failed" and "broken.mpg" in bad["error"] and "\n" not in bad["error"]
    assert "Traceback" not in r.stderr
    for row in rows.values():
        assert row["status"] == "done"
        check_video(proj.root / row["output"])
    assert not (proj.root / bad["output"]).exists() and temps(proj.root) == []


def test_mostly_lost_clip_fails_its_own_job_with_the_transfer_line(proj, client, tmp_path):
    # A sideways recording: no upright face in any frame (issue 15: "wrote 75 frames", 75 lost).
    import repo_data

    proj.add_clips(proj.source, [repo_data.write_rotated_clip("s1", "bbaf2n", tmp_path / "sideways.mp4")])
    jobs = batch.plan_jobs(proj, "sideways,bbaf2n", None, "sparse")
    r = batch.run_batch(proj, jobs, client=client)
    rows = {row["job"]: row for row in r["jobs"]}
    bad = rows[jobs[0].id]
    assert bad["status"] == "failed" and "\n" not in bad["error"], bad
    assert "s1/sideways:" in bad["error"] and "of 75 frames of the source clip are lost" in bad["error"]
    assert "--allow-lost" in bad["error"]
    assert rows[jobs[1].id]["status"] == "done" and r["failed"] == [jobs[0].id]
    assert not (proj.root / jobs[0].out).exists() and temps(proj.root) == []
    # Asked to, the batch transfers it anyway (as ``aamcore transfer --allow-lost``).
    again = batch.plan_jobs(proj, "sideways", None, "sparse", allow_lost=True)
    assert again[0].params()["allow_lost"] is True and "allow_lost" not in jobs[1].params()
    row = batch.run_batch(proj, again, client=client)["jobs"][0]
    assert row["status"] == "done" and row["frames"] == 75, row
    assert probe(proj.root / again[0].out).n_frames == 75


# ---------------------------------------------------------------------------- resume
def test_second_run_does_nothing_and_retraining_redoes_only_that_method(proj, client):
    jobs = batch.plan_jobs(proj, ",".join(UNSEEN), None, ",".join(METHODS))
    r = batch.run_batch(proj, jobs, client=client)
    assert r["done"] == 4, r
    stamps = {j.id: (proj.root / j.out).stat().st_mtime_ns for j in jobs}
    r = batch.run_batch(proj, jobs, client=client)
    assert (r["done"], r["skipped"], r["workers"]) == (0, 4, 0)  # not even a cluster was asked
    assert {j.id: (proj.root / j.out).stat().st_mtime_ns for j in jobs} == stamps
    # Retrain ridge on one pair fewer: its mapping file changes, sparse's does not.
    pairs = load_pairs(proj)
    pairs.reject(next(iter(pairs)).source)
    save_pairs(proj, pairs)
    before = (proj.root / "mappings" / "sparse.npz").read_bytes()
    train(proj, ["ridge"])
    assert (proj.root / "mappings" / "sparse.npz").read_bytes() == before
    r = batch.run_batch(proj, jobs, client=client)
    status = {row["job"]: row["status"] for row in r["jobs"]}
    assert status == {j.id: "done" if j.method == "ridge" else "skipped" for j in jobs}
    for j in jobs:
        changed = (proj.root / j.out).stat().st_mtime_ns != stamps[j.id]
        assert changed == (j.method == "ridge")
    # The project's eye_opening setting changes every video: every job is redone.
    proj.set_setting("eye_opening", "geometric")
    try:
        r = batch.run_batch(proj, jobs, client=client)
        assert (r["done"], r["skipped"]) == (4, 0), r
    finally:
        proj.set_setting("eye_opening", "mapped")


# ---------------------------------------------------------------------------- a worker dies
def test_killed_worker_is_replaced_and_its_job_retried(proj, client):
    jobs = batch.plan_jobs(proj, ",".join(UNSEEN), None, "sparse")
    holder = {}
    t = threading.Thread(target=lambda: holder.update(r=batch.run_batch(proj, jobs, client=client)))
    t.start()
    by_name = {Path(j.out).name: j for j in jobs}
    killed = partial = None
    deadline = time.monotonic() + 240
    while killed is None and time.monotonic() < deadline and t.is_alive():
        for tmp in temps(proj.root):  # a video is being written: kill the worker writing it
            job = by_name.get(tmp.name[1:].rsplit(".", 2)[0])  # not a record's or the table's
            if job is None:
                continue
            for addr, keys in client.processing().items():
                if any(str(k).startswith(f"transfer-{job.id}-") for k in keys):
                    pid = client.run(os.getpid, workers=[addr])[addr]
                    os.kill(pid, signal.SIGKILL)
                    killed, partial = pid, tmp.exists()  # the dead writer's half-written file
                    break
            if killed:
                break
        time.sleep(0.05)
    t.join(300)
    assert killed is not None, "no job was caught writing its video"
    assert partial, "the killed job had finished writing already"
    r = holder["r"]
    assert r["failed"] == [] and r["done"] == 2, r
    assert all(row["worker"] != killed for row in r["jobs"])
    for row in r["jobs"]:
        check_video(proj.root / row["output"])
    assert temps(proj.root) == []


# ---------------------------------------------------------------------------- track on the executor
def test_cli_track_with_workers(proj):
    r = aamcore("track", proj.root, "--subject", proj.target, "--workers", "2", "--json")
    assert r.returncode == 0, r.stderr
    clips = proj.clip_names(proj.target)
    assert json.loads(r.stdout) == {"subjects": {proj.target: {"clips": len(clips), "frames": 75 * len(clips),
                                                                "lost": 0}}}
    assert all(proj.track_path(proj.target, c).is_file() for c in clips)
    assert not proj.track_path(proj.source, "bbaf2n").exists()


# ---------------------------------------------------------------------------- following and cancelling (GUI)
def test_on_job_reports_each_job_and_cancel_leaves_nothing(proj, client):
    jobs = batch.plan_jobs(proj, ",".join(UNSEEN), None, "sparse")
    events, lock = [], threading.Lock()

    def on_job(job_id, status, info):
        with lock:
            events.append((job_id, status, info))

    r = batch.run_batch(proj, jobs[:1], client=client, on_job=on_job)
    assert r["done"] == 1
    mine = [(s, i) for j, s, i in events if j == jobs[0].id]
    assert mine[0][0] == "queued" and mine[-1][0] == "done" and mine[-1][1]["frames"] == 75
    running = [i for s, i in mine if s == "running"]
    assert running and running[-1] == {"done": 75, "total": 75}  # the last frame always reports
    assert all(s == "running" for s, _ in mine[1:-1])

    # Both again: the first is current (skipped), the second is cancelled mid-run.
    events.clear()
    cancel = threading.Event()

    def on_job_cancel(job_id, status, info):
        on_job(job_id, status, info)
        if status == "running" and (info["done"] or 0) >= 10:
            cancel.set()  # from Dask's thread, as a GUI's button would from its own

    with pytest.raises(batch.Cancelled, match="batch cancelled: 1 of 2 jobs not done"):
        batch.run_batch(proj, jobs, client=client, on_job=on_job_cancel, cancel=cancel)
    final = {j: s for j, s, _ in events if s not in ("queued", "running")}
    assert final == {jobs[0].id: "skipped", jobs[1].id: "cancelled"}
    assert [s for j, s, _ in events if j == jobs[1].id][-1] == "cancelled"  # nothing after the final status
    assert not (proj.root / jobs[1].out).exists() and temps(proj.root) == []
    table = {t["job"]: t["status"] for t in json.loads((proj.root / "exports" / "batch.json").read_text())["jobs"]}
    assert table == final
    # A re-run does the cancelled job only.
    r = batch.run_batch(proj, jobs, client=client)
    assert (r["done"], r["skipped"]) == (1, 1)
    check_video(proj.root / jobs[1].out)
