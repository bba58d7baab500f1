"""A batch queued from the GUI (issue 18), run as a child process; and its job table.

``python -m curator_gui.model.batch_run PROJECT OPTIONS_JSON`` plans the jobs as
``aamcore batch`` does (:func:`aamcore.steps.batch.plan_jobs`: clips, scenes, methods,
layout) and runs them with :func:`aamcore.steps.batch.run_batch` on a local Dask
cluster of ``workers`` processes.  It prints one line per event on stdout::

    job {"job": ID, "status": "queued" | "running" | "done" | ..., "info": {...}}
    log MESSAGE                 (the Dask dashboard's address, a failed job)
    result {json}               (run_batch's result: the rows of exports/batch.json)
    cancelled MESSAGE
    error MESSAGE               (a user error: no clip to transfer, unknown method...)

and stops when it reads ``cancel`` on stdin, or when stdin closes (the editor went
away): running jobs stop at their next frame and delete their temporary files.

Why a process and not a thread of the editor: a ``LocalCluster`` runs its scheduler
and the workers' nannies on an event loop in the process that starts it (heartbeats,
memory monitors, results), and the batch hashes its inputs first; none of that shares
the editor's interpreter lock this way (as :mod:`curator_gui.model.rebuild`).  The
worker processes are the child's children: they end with it.

:class:`BatchTable` is the Qt-free state of the queue the panel draws.
"""

from __future__ import annotations

import json
import sys
import threading
from dataclasses import dataclass, field

#: What ``status`` may be, in the order the panel explains them.
STATUSES = ("queued", "running", "done", "skipped", "failed", "cancelled")
#: What the panel shows for each (skipped: the output is current, nothing to redo).
STATUS_TEXT = {"queued": "queued", "running": "running", "done": "done", "skipped": "skipped (current)",
               "failed": "failed", "cancelled": "cancelled"}


def batch_options(clips="unseen", onto=None, methods=None, layout="target", workers=None, force=False,
                  dashboard=True) -> dict:
    """The options of a queued batch, as ``aamcore batch`` takes them.

    Parameters
    ----------
    clips : "unseen", "all", or a list of source clip names
    onto : None (the target's first clip), "all", or a list of ``TARGET_CLIP[:INDEX]``
    methods : None (the project's default), "all" (every trained one), or a list
    layout : "target" or "side-by-side"
    workers : int, optional
        Local cluster size (default: one worker process per core).
    """
    def as_list(v):
        return list(v) if isinstance(v, (list, tuple)) else v

    return {"clips": as_list(clips), "onto": as_list(onto), "methods": as_list(methods), "layout": layout,
            "workers": workers, "force": bool(force), "dashboard": bool(dashboard)}


def command(root, options: dict) -> list:
    """The child's arguments after ``python``: ``["-m", "curator_gui.model.batch_run", ...]``."""
    return ["-m", "curator_gui.model.batch_run", str(root), json.dumps(options)]


def parse_line(line: str):
    """``(kind, value)`` of one line of the child's stdout, or None for anything else.

    kinds: ``job`` (dict), ``log`` / ``cancelled`` / ``error`` (str), ``result`` (dict).
    """
    kind, _, rest = line.strip().partition(" ")
    if kind in ("job", "result"):
        try:
            return kind, json.loads(rest)
        except ValueError:
            return None
    if kind in ("log", "cancelled", "error"):
        return kind, rest
    return None


def plan(project, options: dict) -> list:
    """The jobs of ``options`` (:func:`batch_options`), checked as the CLI checks them."""
    from aamcore.steps.batch import plan_jobs

    o = options
    return plan_jobs(project, o.get("clips") or "unseen", o.get("onto"), o.get("methods"), o.get("layout", "target"))


def run(project, options: dict, emit, cancel=None) -> dict:
    """Plan and run a batch, telling ``emit(kind, value)`` every event (see the module).

    Raises what :func:`aamcore.steps.batch.run_batch` raises (``Cancelled`` when
    ``cancel`` is set).
    """
    from aamcore.steps.batch import run_batch

    jobs = plan(project, options)
    return run_batch(project, jobs, workers=options.get("workers"), force=options.get("force", False),
                     dashboard=options.get("dashboard", True), cancel=cancel,
                     log=lambda m: emit("log", m),
                     on_job=lambda job, status, info: emit("job", {"job": job, "status": status, "info": info}))


# ---------------------------------------------------------------------------- the table (Qt-free)
@dataclass
class JobState:
    """One row of the queue: a job, its status and what is known of it."""

    job: str
    clip: str = ""
    onto: str = ""
    method: str = ""
    layout: str = ""
    output: str = ""
    status: str = "queued"
    done: int = 0
    total: int | None = None
    frames: int | None = None
    seconds: float | None = None
    error: str | None = None

    def status_text(self) -> str:
        """``running 30 / 75``, ``failed: <its one-line message>``, ``skipped (current)``..."""
        if self.status == "running":
            return f"running {self.done} / {self.total}" if self.total else "running"
        if self.status == "failed" and self.error:
            return f"failed: {self.error}"
        return STATUS_TEXT.get(self.status, self.status)

    def fraction(self) -> float:
        """How far the job is, 0 to 1 (a finished job is 1 whatever its status)."""
        if self.status in ("done", "skipped", "failed", "cancelled"):
            return 1.0
        if self.status == "running" and self.total:
            return min(1.0, self.done / self.total)
        return 0.0


@dataclass
class BatchTable:
    """The jobs of one batch in their order, updated from the child's events."""

    rows: dict = field(default_factory=dict)

    def update(self, event: dict) -> JobState:
        """Apply one ``job`` event (``{"job", "status", "info"}``); returns the row."""
        info = event.get("info") or {}
        row = self.rows.get(event["job"])
        if row is None:
            row = self.rows[event["job"]] = JobState(event["job"])
        if row.status in ("done", "skipped", "failed", "cancelled") and event["status"] == "running":
            return row  # a late progress event: the final status stands
        row.status = event["status"]
        if "inputs" in info:  # a row of the table
            self._from_row(row, info)
        elif row.status == "running":
            row.done, row.total = int(info.get("done") or 0), info.get("total")
        return row

    def load(self, table: list) -> None:
        """Replace the rows by those of ``exports/batch.json`` (``{"jobs": [...]}``'s list)."""
        self.rows = {}
        for r in table:
            row = self.rows[r["job"]] = JobState(r["job"], status=r.get("status", ""))
            self._from_row(row, r)

    @staticmethod
    def _from_row(row: JobState, r: dict) -> None:
        inputs = r.get("inputs") or {}
        row.clip, row.onto = inputs.get("clip", row.clip), inputs.get("onto", row.onto)
        row.method, row.layout = inputs.get("method", row.method), inputs.get("layout", row.layout)
        row.output = r.get("output") or row.output
        row.frames, row.seconds, row.error = r.get("frames"), r.get("seconds"), r.get("error")
        if row.status in ("done", "skipped") and row.frames:
            row.done = row.total = row.frames

    def counts(self) -> dict:
        """``{status: how many}`` over every status (zeros included)."""
        out = dict.fromkeys(STATUSES, 0)
        for r in self.rows.values():
            out[r.status] = out.get(r.status, 0) + 1
        return out

    def summary(self) -> str:
        """``2 done, 1 skipped, 0 failed of 3`` (and what is queued / running / cancelled)."""
        c = self.counts()
        parts = [f"{c['done']} done", f"{c['skipped']} skipped", f"{c['failed']} failed"]
        parts += [f"{c[k]} {k}" for k in ("running", "queued", "cancelled") if c[k]]
        return ", ".join(parts) + f" of {len(self.rows)}"

    def fraction(self) -> float:
        """How far the whole batch is, 0 to 1 (jobs weigh the same)."""
        return sum(r.fraction() for r in self.rows.values()) / len(self.rows) if self.rows else 0.0


# ---------------------------------------------------------------------------- the child process
def main(argv=None) -> int:
    from aamcore.errors import AamError, Cancelled
    from aamcore.project.project import Project

    argv = sys.argv[1:] if argv is None else argv
    if len(argv) != 2:
        sys.stdout.write("error usage: python -m curator_gui.model.batch_run PROJECT OPTIONS_JSON\n")
        return 2
    out_lock = threading.Lock()  # job events come from Dask's thread too: whole lines only

    def emit(kind, value) -> None:
        text = value if isinstance(value, str) else json.dumps(value, default=str)
        with out_lock:
            sys.stdout.write(f"{kind} {text}\n")
            sys.stdout.flush()

    cancel = threading.Event()

    def watch_stdin() -> None:
        for line in sys.stdin:
            if line.strip() == "cancel":
                break
        cancel.set()  # "cancel", or the editor closed our stdin (it quit or died)

    threading.Thread(target=watch_stdin, name="batch-cancel", daemon=True).start()
    try:
        result = run(Project.open(argv[0]), json.loads(argv[1]), emit, cancel)
    except Cancelled as e:
        emit("cancelled", str(e))
        return 1
    except AamError as e:
        emit("error", str(e))
        return 2
    emit("result", result)
    return 0


if __name__ == "__main__":  # pragma: no cover - run by the batch panel as a child process
    sys.exit(main())
