"""The ``batch`` command and ``track --workers``: the CLI side of :mod:`aamcore.steps.batch`."""

from __future__ import annotations

import json
import sys
from pathlib import Path

from aamcore.cli.argtypes import bounded_int
from aamcore.cli.progress import ProgressBar
from aamcore.errors import AamError
from aamcore.project.project import Project
from aamcore.steps.batch import (
    LAYOUTS,
    BatchFailed,
    Hasher,
    is_current,
    job_inputs,
    load_plan,
    plan_jobs,
    run_batch,
    track_many,
)
from aamcore.steps.models import _subjects

#: Most local worker processes ``--workers`` starts (each holds two models in memory).
MAX_WORKERS = 256


def add_batch_arguments(sp) -> None:
    """The options of ``aamcore batch`` on its subparser."""
    sp.add_argument("--clips", default="unseen", metavar="unseen|all|LIST", help="source clips (default: unseen)")
    sp.add_argument("--onto", default=None, metavar="all|LIST",
                    help="target scenes TARGET_CLIP[:INDEX] (default: the target's first clip)")
    sp.add_argument("--methods", default=None, metavar="all|LIST", help="mapping methods (default: the project's)")
    sp.add_argument("--layout", choices=list(LAYOUTS), default="target")
    sp.add_argument("--landmarks", action="store_true", help="overlay the transferred landmarks")
    sp.add_argument("--allow-lost", action="store_true",
                    help="transfer a source clip or scene whose track is mostly lost anyway (as transfer)")
    sp.add_argument("--plan", metavar="FILE", help="TOML or JSON plan, one entry per job (instead of the flags)")
    add_executor_arguments(sp)
    sp.add_argument("--force", action="store_true", help="redo jobs whose output is current")
    sp.add_argument("--dry-run", action="store_true", help="list the jobs and which are current; run nothing")


def add_executor_arguments(sp) -> None:
    sp.add_argument("--workers", type=bounded_int(1, MAX_WORKERS), default=None, metavar="N",
                    help=f"local cluster of N worker processes, 1 to {MAX_WORKERS} (default: one per core)")
    sp.add_argument("--scheduler", default=None, metavar="ADDRESS",
                    help="use an existing Dask scheduler, e.g. tcp://host:8786")


def cli_batch_command(args) -> dict:
    """``aamcore batch``: open the project and run :func:`cli_batch`."""
    return cli_batch(Project.open(args.project), args)


def cli_batch(project, args) -> dict:

    if args.plan:
        jobs = load_plan(project, args.plan)
    else:
        jobs = plan_jobs(project, args.clips, args.onto, args.methods, args.layout, args.landmarks,
                         args.allow_lost)
    if args.workers is not None and args.workers < 1:
        raise AamError(f"--workers must be at least 1, got {args.workers}")
    if args.dry_run:
        hasher = Hasher(project.root)
        rows = [{"job": j.id, "output": j.out, "inputs": j.params(),
                 "current": is_current(project.root, j, job_inputs(project, j, hasher))} for j in jobs]
        for r in rows:
            print(f"{'current' if r['current'] else 'to do  '}  {r['job']}", file=sys.stderr)
        return {"jobs": rows}
    r = run_batch(project, jobs, workers=args.workers, scheduler=args.scheduler, progress=ProgressBar("batch"),
                  log=lambda m: print(m, file=sys.stderr, flush=True), force=args.force)
    print(f"batch: {r['done']} done, {r['skipped']} skipped, {len(r['failed'])} failed "
          f"in {r['seconds']:.1f} s; results in {Path(project.root) / 'exports' / 'batch.json'}", file=sys.stderr)
    if r["failed"]:
        if args.json:  # the CLI prints nothing on stdout after an error: the table goes first
            print(json.dumps(r, allow_nan=False, default=str))
        raise BatchFailed(r["failed"], len(jobs))
    return r


def cli_track_many(project, args) -> dict:
    """``aamcore track --workers N`` / ``--scheduler``: one job per clip on the executor."""

    items = []
    for subject in _subjects(project, args.subject):
        if args.clip:
            project.clip(subject, args.clip)
        items += [(subject, c) for c in ([args.clip] if args.clip else project.clip_names(subject))]
    if not items:
        raise AamError(f"{project.root}: no clip to track")
    res = track_many(project, items, args.algorithm, workers=args.workers, scheduler=args.scheduler,
                     progress=ProgressBar("tracking"), log=lambda m: print(m, file=sys.stderr, flush=True))
    out: dict[str, dict] = {}
    for (subject, _clip), r in res.items():
        s = out.setdefault(subject, {"clips": 0, "frames": 0, "lost": 0})
        if r["status"] == "done":
            s["clips"] += 1
            s["frames"] += r["frames"]
            s["lost"] += r["lost"]
    for subject, s in out.items():
        n = s["clips"]
        print(f"tracked {subject}: {s['frames']} frames in {n} clip{'' if n == 1 else 's'}, {s['lost']} lost",
              file=sys.stderr)
    failed = [f"{s}/{c}: {r['error']}" for (s, c), r in res.items() if r["status"] == "failed"]
    if failed:
        raise AamError(f"{len(failed)} of {len(items)} clips failed to track; first: {failed[0]}")
    return {"subjects": out}
