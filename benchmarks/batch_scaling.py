"""Batch scaling on Dask (issue 18): jobs per minute with 1 and 2 workers, overhead
against the same transfers run one after another in one process, and the
scheduling overhead per job.

Steps (a copy of the demo project in ``benchmarks/out/batch_scaling/``, trained
once: ridge and sparse, source and target clips tracked, so that every job is a
transfer and nothing else):

1. ``sequential``: the jobs' transfers one after another in one fresh Python
   process (``transfer_clip`` in a loop), with BLAS at one thread as on a Dask
   worker (the nanny sets ``OMP/OPENBLAS/MKL_NUM_THREADS=1``).  Timed from the
   process start (imports and model loading included, as in a worker).
2. ``batch`` with 1 and with 2 workers, each twice: ``end_to_end`` is
   ``run_batch`` starting its own local cluster, what ``aamcore batch`` costs;
   ``warm`` runs on a cluster already started whose workers imported aamcore
   and loaded the models and mappings (the steady state of a long batch), against the
   sequential run's time after the same warm-up.  Every job is redone (``force``).
3. ``scheduling``: 200 jobs that do nothing, through the same submit / gather path,
   on 2 workers: wall time per job.

Usage::

    .venv/bin/python benchmarks/batch_scaling.py --save    # writes benchmarks/results/batch_scaling.json

The machine has 2 cores and may be shared: the load average before and after
each phase is in the output; ratios are from one run.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(Path(__file__).resolve().parent))

import _results  # noqa: E402

OUT = ROOT / "benchmarks" / "out" / "batch_scaling"
CLIPS = ["bbaf2n", "lrbr4n"]
METHODS = ["ridge", "sparse"]
LAYOUTS = ["target", "side-by-side"]
ONE_THREAD = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


def say(*a):
    print(*a, file=sys.stderr, flush=True)


def load():
    return [round(x, 2) for x in os.getloadavg()]


def autogroup():
    """Linux's autogroup shares the CPU between sessions, not processes: on a busy machine
    a session's share does not grow with its number of worker processes."""
    try:
        return Path("/proc/sys/kernel/sched_autogroup_enabled").read_text().strip() == "1"
    except OSError:
        return None


def prepare(fresh: bool) -> Path:
    from aamcore.project.project import Project
    from aamcore.steps import correspondence as sc
    from aamcore.steps import landmarks as sl
    from aamcore.steps import mappings as sm
    from aamcore.steps import models as smod

    root = OUT / "project"
    stamp = root / ".prepared"
    if stamp.exists() and not fresh:
        return root
    shutil.rmtree(root, ignore_errors=True)
    shutil.copytree(ROOT / "projects" / "demo", root)
    p = Project.open(root)
    say("preparing the project (build, pairs, train, track)")
    for s in (p.source, p.target):
        smod.build_subject(p, s)
        if p.reference_frame(s) is None:
            p.set_reference_frame(s, sc.suggest_reference(p, s))
    sc.candidates(p, p.settings.get("delta"), p.settings.get("top_k", 5))
    sc.auto_accept(p, p.settings.get("auto_pairs", 100))
    sm.train(p, METHODS)
    sl.track_subject(p, p.source, CLIPS)
    sl.track_subject(p, p.target)
    stamp.write_text("ok\n")
    return root


def plan(project):
    from aamcore.steps.batch import plan_jobs

    return [j for lay in LAYOUTS for j in plan_jobs(project, ",".join(CLIPS), "all", ",".join(METHODS), lay)]


SEQUENTIAL = r"""
import json, sys, time
t0 = time.perf_counter()
from aamcore.steps.transfer import transfer_clip
from aamcore.project.project import Project
root, jobs = sys.argv[1], json.loads(sys.argv[2])
p = Project.open(root)
from aamcore.steps.transfer import prepare_transfer
for m in sorted({j["method"] for j in jobs}):  # models and mappings cached, as on a warm worker
    prepare_transfer(p, m)
t_warm = time.perf_counter()
cpu = []
for j in jobs:
    c0 = time.process_time()
    transfer_clip(p, j["clip"], f"{root}/exports/seq/{j['id']}.mp4", j["onto"], j["method"], j["layout"])
    cpu.append(time.process_time() - c0)
print(json.dumps({"seconds_in_process": time.perf_counter() - t0, "job_cpu_seconds": cpu,
                  "seconds_jobs_only": time.perf_counter() - t_warm,
                  "process_cpu_seconds": time.process_time()}))
"""


def sequential(root: Path, jobs) -> dict:
    from dataclasses import asdict

    env = {**os.environ, **ONE_THREAD, "PYTHONPATH": str(ROOT)}
    l0 = load()
    t0 = time.perf_counter()
    r = subprocess.run([sys.executable, "-c", SEQUENTIAL, str(root), json.dumps([asdict(j) for j in jobs])],
                       env=env, capture_output=True, text=True, check=True)
    wall = time.perf_counter() - t0
    inner = json.loads(r.stdout.strip().splitlines()[-1])
    return {"seconds": round(wall, 2), "seconds_in_process": round(inner["seconds_in_process"], 2),
            "cores_used": round(inner["process_cpu_seconds"] / inner["seconds_in_process"], 2),
            "seconds_jobs_only": round(inner["seconds_jobs_only"], 2),
            "job_cpu_seconds_sum": round(sum(inner["job_cpu_seconds"]), 2),
            "process_cpu_seconds": round(inner["process_cpu_seconds"], 2),
            "jobs_per_min": round(60 * len(jobs) / wall, 2), "load_before": l0, "load_after": load()}


def cluster(n):
    from distributed import Client

    from aamcore.steps.batch import local_cluster

    c = local_cluster(n, dashboard=False)
    return c, Client(c)


def _warm_import():
    import aamcore.steps.transfer
    import aamcore.transfer.render  # noqa: F401

    return os.getpid()


def _warm_models(root, methods):
    from aamcore.project.project import Project
    from aamcore.steps.transfer import prepare_transfer

    p = Project.open(root)
    for m in methods:
        prepare_transfer(p, m)
    return os.getpid()


def batch_run(project, jobs, n, warm: bool) -> dict:
    from aamcore.steps.batch import run_batch

    l0 = load()
    if warm:
        c, client = cluster(n)
        client.run(_warm_models, str(project.root), sorted({j.method for j in jobs}))
        t0 = time.perf_counter()
        r = run_batch(project, jobs, client=client, force=True)
        wall = time.perf_counter() - t0
        client.close()
        c.close()
    else:
        t0 = time.perf_counter()
        r = run_batch(project, jobs, workers=n, force=True, dashboard=False)
        wall = time.perf_counter() - t0
    assert not r["failed"], r["failed"]
    job_s = sum(row["seconds"] for row in r["jobs"])
    cpu_s = sum(row["cpu_seconds"] for row in r["jobs"])
    return {"workers": n, "seconds": round(wall, 2), "jobs_per_min": round(60 * len(jobs) / wall, 2),
            "job_seconds_sum": round(job_s, 2), "job_cpu_seconds_sum": round(cpu_s, 2),
            # jobs in flight on average, and the cores they actually got (CPU / wall)
            "concurrency": round(job_s / wall, 2), "cores_used": round(cpu_s / wall, 2),
            "load_before": l0, "load_after": load()}


def scheduling(n_jobs=200, n_workers=2) -> dict:
    from aamcore.steps.batch import Executor, _key, noop_task

    c, client = cluster(n_workers)
    client.run(_warm_import)
    l0 = load()
    with Executor(client=client) as ex:
        t0 = time.perf_counter()
        futures = {i: ex.submit(noop_task, i, key=_key("noop", str(i))) for i in range(n_jobs)}
        res = ex.gather(futures)
        wall = time.perf_counter() - t0
    client.close()
    c.close()
    assert res == {i: i for i in range(n_jobs)}
    return {"jobs": n_jobs, "workers": n_workers, "seconds": round(wall, 3),
            "ms_per_job": round(1000 * wall / n_jobs, 2), "load_before": l0, "load_after": load()}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    _results.add_arguments(ap)
    ap.add_argument("--fresh", action="store_true", help="prepare the project again")
    args = ap.parse_args(argv)
    run = _results.Run("batch_scaling", argv)

    from aamcore.project.project import Project

    root = prepare(args.fresh)
    project = Project.open(root)
    jobs = plan(project)
    out = {"machine": {"cpus": os.cpu_count(), "load_at_start": load(), "sched_autogroup": autogroup(),
                       "note": "2-core machine shared with other engineers' work during the run: "
                               "absolute times are inflated by their load; ratios from one run"},
           "jobs": len(jobs),
           "job_kinds": f"{len(CLIPS)} clips x 2 target scenes x {len(METHODS)} methods x {len(LAYOUTS)} layouts, "
                        "75 frames each"}
    say(f"sequential: {len(jobs)} transfers in one process")
    out["sequential"] = sequential(root, jobs)
    for warm in (False, True):
        name = "warm" if warm else "end_to_end"
        out[name] = {}
        for n in (1, 2):
            say(f"batch {name}, {n} worker(s)")
            out[name][str(n)] = batch_run(project, jobs, n, warm)
        one, two = out[name]["1"], out[name]["2"]
        out[name]["speedup_2_vs_1"] = round(two["jobs_per_min"] / one["jobs_per_min"], 3)
        seq = out["sequential"]["seconds_jobs_only" if warm else "seconds"]
        out[name]["overhead_1_worker_vs_sequential"] = round(one["seconds"] / seq - 1, 3)
    say("scheduling: 200 tiny jobs")
    out["scheduling"] = scheduling()
    out["targets"] = {
        "speedup_2_vs_1 >= 1.7": out["warm"]["speedup_2_vs_1"] >= 1.7,
        "overhead <= 10 %": out["end_to_end"]["overhead_1_worker_vs_sequential"] <= 0.10,
        "scheduling < 50 ms per job": out["scheduling"]["ms_per_job"] < 50,
    }
    out["machine"]["load_at_end"] = load()
    run.finish(out, save=args.save, print_json=args.json)
    if not args.json:
        for k, v in out.items():
            say(f"{k}: {v}")


if __name__ == "__main__":
    main()
