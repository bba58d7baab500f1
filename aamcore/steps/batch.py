"""Batch transfer (and tracking) as jobs on Dask (``aamcore batch``, issue 18).

The same code runs on a local cluster (``dask.distributed.LocalCluster``: one
worker *process* per core, one thread each) and on an existing cluster given
by its scheduler address (``dask scheduler`` + ``dask worker``, Kubernetes,
Slurm through dask-jobqueue).  On a cluster every worker must see the project
folder at the same path (a shared file system) and have ``aamcore`` installed.

A job is one transfer: source clip, target scene (``onto``), mapping method and
layout, and the ``.mp4`` it writes.  Each job

* opens the project and reads only what it needs (two models, one mapping, two
  clips and their tracks); frames stream through, so a worker's memory does not
  grow with the clip's length;
* writes its video atomically (:class:`aamcore.video.VideoWriter`: a temporary
  file renamed when complete).  A temporary file left by a worker that was
  killed is removed when the job is retried and at the end of the batch;
* records what it was made from in a small sidecar JSON next to the output,
  ``.<output name>.batch.json``: the sha256 of every input file (clips, tracks,
  models, mapping, annotations), the parameters and the library version.  A job
  whose output exists and whose record matches the inputs now is skipped.

A user error inside a job (:class:`aamcore.errors.AamError`: a corrupt clip, a
missing mapping) fails that job with its one-line message; the other jobs go
on.  An unexpected exception is retried (``retries``); a worker that dies is
replaced (by its nanny) and the scheduler runs its task again elsewhere (up to
``distributed.scheduler.allowed-failures`` times).

A caller can follow each job (``on_job``: queued, running with its frames done,
then done / skipped / failed / cancelled) and cancel the batch (``cancel``): the workers report
their frames as Dask events (``Worker.log_event`` -> ``Client.subscribe_topic``) and
stop at the next frame once the batch's ``distributed.Event`` is set; the writer
deletes its temporary file, so a cancelled job leaves nothing behind.

Dask is an optional dependency (``pip install 'aam-curator[distributed]'``):
this module imports it only when a batch runs.
"""

from __future__ import annotations

import csv
import hashlib
import io
import json
import os
import threading
import time
from dataclasses import asdict, dataclass
from pathlib import Path

from aamcore import __version__
from aamcore.errors import AamError, Cancelled
from aamcore.io import atomic
from aamcore.io.atomic import atomic_write_json, atomic_write_text
from aamcore.progress import report
from aamcore.project.project import Project
from aamcore.steps.landmarks import track_subject
from aamcore.steps.mappings import trained_methods
from aamcore.steps.transfer import TRANSFER_METHODS, eye_opening_for, parse_onto, transfer_clip

#: Dask retries of a job that raised something other than an AamError.
RETRIES = 2
RECORD_SUFFIX = ".batch.json"
LAYOUTS = ("target", "side-by-side")


def export_name(clip: str, method: str, onto: str, layout: str = "target", landmarks: bool = False) -> str:
    """The file name an export of ``clip`` onto scene ``onto`` (``CLIP`` or ``CLIP:INDEX``)
    gets by default, in a batch and in the GUI's Export dialog alike:
    ``CLIP_METHOD_on_SCENE[_side-by-side][_landmarks].mp4``."""
    suffix = ("" if layout == "target" else f"_{layout}") + ("_landmarks" if landmarks else "")
    return f"{clip}_{method}_on_{onto.replace(':', '-')}{suffix}.mp4"


class BatchFailed(AamError):
    """Some jobs failed (the others finished): exit status 1, and names the jobs."""

    exit_code = 1

    def __init__(self, failed: list, total: int):
        self.failed = list(failed)
        names = ", ".join(self.failed[:10]) + (", ..." if len(self.failed) > 10 else "")
        super().__init__(f"{len(self.failed)} of {total} jobs failed: {names} (see exports/batch.json)")


# ---------------------------------------------------------------------------- jobs
@dataclass
class Job:
    """One transfer.  ``out`` is relative to the project root (or absolute)."""

    clip: str
    onto: str
    method: str
    layout: str = "target"
    out: str = ""
    landmarks: bool = False
    id: str = ""
    #: Transfer a mostly lost source clip or scene anyway (``--allow-lost``; otherwise the
    #: job fails with the transfer's line naming the lost frames).
    allow_lost: bool = False

    def __post_init__(self):
        if not self.out:
            self.out = f"exports/{export_name(self.clip, self.method, self.onto, self.layout, self.landmarks)}"
        if not self.id:
            self.id = Path(self.out).stem

    def params(self) -> dict:
        p = {"clip": self.clip, "onto": self.onto, "method": self.method, "layout": self.layout,
             "landmarks": bool(self.landmarks)}
        if self.allow_lost:  # only when set: outputs recorded before the option stay current
            p["allow_lost"] = True
        return p


def split_list(text) -> list:
    """``"a,b, c"`` -> ``["a", "b", "c"]`` (a list is passed through)."""
    if text is None:
        return []
    if isinstance(text, (list, tuple)):
        return [str(t).strip() for t in text if str(t).strip()]
    return [t.strip() for t in str(text).split(",") if t.strip()]


def _check_job(project, job: Job, where: str = "") -> Job:

    pre = f"{where}: " if where else ""
    try:
        project.clip(project.source, job.clip)
        parse_onto(project, job.onto)
    except AamError as e:
        raise AamError(f"{pre}{e}") from None
    if job.method not in TRANSFER_METHODS:
        raise AamError(f"{pre}unknown method {job.method!r}; choose one of {', '.join(TRANSFER_METHODS)}")
    if job.layout not in LAYOUTS:
        raise AamError(f"{pre}unknown layout {job.layout!r}; choose one of {', '.join(LAYOUTS)}")
    if not job.out.lower().endswith(".mp4"):
        raise AamError(f"{pre}{job.out}: the output must be an .mp4 file")
    return job


def plan_jobs(project, clips="unseen", onto=None, methods=None, layout="target", landmarks=False,
              allow_lost=False) -> list:
    """The jobs of ``aamcore batch``'s flags: every clip x scene x method.

    Parameters
    ----------
    clips : "unseen", "all", or a list / comma-separated names of source clips
    onto : None (the target's first clip), "all" (every target clip), or a list of
        ``TARGET_CLIP[:INDEX]``
    methods : None (the project's default method), "all" (every trained one), or a list
    layout : "target" or "side-by-side"
    allow_lost : bool
        Transfer mostly lost clips anyway (:attr:`Job.allow_lost`).
    """

    if clips in (None, "unseen"):
        names = project.unseen_clips(project.source)
    elif clips == "all":
        names = project.clip_names(project.source)
    else:
        names = split_list(clips)
    if onto in (None, ""):
        scenes = [project.clip_names(project.target)[0]]
    elif onto == "all":
        scenes = project.clip_names(project.target)
    else:
        scenes = split_list(onto)
    if methods in (None, ""):
        ms = [project.settings.get("default_method", "sparse")]
    elif methods == "all":
        ms = trained_methods(project)
        if not ms:
            raise AamError(f"{project.root}: no trained mapping; run 'aamcore train' first")
    else:
        ms = split_list(methods)
    if not names:
        raise AamError(f"{project.root}: no source clip to transfer (--clips {clips})")
    jobs = [_check_job(project, Job(c, s, m, layout, landmarks=landmarks, allow_lost=allow_lost))
            for c in names for s in scenes for m in ms]
    return _unique(jobs)


def _unique(jobs) -> list:
    seen: dict = {}
    out: list = []
    for j in jobs:
        if j.out in seen:
            if seen[j.out].params() != j.params():
                raise AamError(f"two jobs write {j.out}: {seen[j.out].id} and {j.id}")
            continue
        seen[j.out] = j
        out.append(j)
    ids = [j.id for j in out]
    if len(set(ids)) != len(ids):
        raise AamError("two jobs have the same name; give each a distinct 'out'")
    return out


def load_plan(project, path) -> list:
    """Jobs from a TOML or JSON plan file.

    TOML::

        [defaults]            # optional: any job key
        method = "sparse"
        layout = "target"

        [[job]]
        clip = "bbaf2n"
        onto = "lrwp9a"       # optional: the target's first clip
        method = "ridge"      # optional: defaults, then the project's default method
        out = "exports/bbaf2n_ridge.mp4"   # optional, relative to the project
        allow_lost = true     # optional: transfer a mostly lost clip anyway

    JSON: ``{"defaults": {...}, "jobs": [{...}, ...]}`` or just the list of jobs.
    """
    path = Path(path)
    try:
        raw = path.read_bytes()
    except OSError as e:
        raise AamError(f"{path}: cannot read plan ({e.strerror})") from None
    try:
        if path.suffix.lower() == ".toml":
            import tomllib

            data = tomllib.loads(raw.decode("utf-8"))
        else:
            data = json.loads(raw.decode("utf-8"))
    except (ValueError, UnicodeDecodeError) as e:  # tomllib.TOMLDecodeError, JSONDecodeError
        kind = "TOML" if path.suffix.lower() == ".toml" else "JSON"
        raise AamError(f"{path}: not a valid {kind} plan ({e})") from None
    if isinstance(data, list):
        data = {"jobs": data}
    if not isinstance(data, dict):
        raise AamError(f"{path}: a plan is a table with 'job' entries (or a JSON list of jobs)")
    defaults = data.get("defaults", {})
    entries = data.get("job", data.get("jobs"))
    if not isinstance(defaults, dict) or not isinstance(entries, list) or not entries:
        raise AamError(f"{path}: expected [defaults] and at least one [[job]] entry (JSON: \"jobs\": [...])")
    keys = {"clip", "onto", "method", "layout", "out", "landmarks", "id", "allow_lost"}
    default_onto = project.clip_names(project.target)[0]
    jobs = []
    for k, entry in enumerate(entries, 1):
        where = f"{path}: job {k}"
        if not isinstance(entry, dict):
            raise AamError(f"{where}: expected a table of keys {sorted(keys)}")
        spec = {**defaults, **entry}
        bad = sorted(set(spec) - keys)
        if bad:
            raise AamError(f"{where}: unknown key {bad[0]!r}; expected some of {sorted(keys)}")
        if "clip" not in spec:
            raise AamError(f"{where}: no 'clip'")
        job = Job(clip=str(spec["clip"]), onto=str(spec.get("onto") or default_onto),
                  method=str(spec.get("method") or project.settings.get("default_method", "sparse")),
                  layout=str(spec.get("layout", "target")), out=str(spec.get("out", "")),
                  landmarks=bool(spec.get("landmarks", False)), id=str(spec.get("id", "")),
                  allow_lost=bool(spec.get("allow_lost", False)))
        jobs.append(_check_job(project, job, where))
    return _unique(jobs)


# ---------------------------------------------------------------------------- inputs
class Hasher:
    """sha256 of files, cached by (size, mtime) in ``exports/.batch-hashes.json``."""

    def __init__(self, root: Path):
        self.root = Path(root)
        self.path = self.root / "exports" / ".batch-hashes.json"
        try:
            self.cache = json.loads(self.path.read_text())
        except (OSError, ValueError):
            self.cache = {}
        self.dirty = False

    def __call__(self, rel: str):
        p = self.root / rel
        try:
            st = p.stat()
        except OSError:
            return None  # missing: never matches a record
        key = [st.st_size, st.st_mtime_ns]
        hit = self.cache.get(rel)
        if hit and hit[:2] == key:
            return hit[2]
        h = hashlib.sha256()
        with open(p, "rb") as f:
            for block in iter(lambda: f.read(1 << 20), b""):
                h.update(block)
        self.cache[rel] = key + [h.hexdigest()]
        self.dirty = True
        return h.hexdigest()

    def tree(self, rel: str):
        """One digest of every file under a folder (names and contents)."""
        folder = self.root / rel
        h = hashlib.sha256()
        for p in sorted(folder.rglob("*")) if folder.is_dir() else []:
            if p.is_file():
                r = p.relative_to(self.root).as_posix()
                h.update(f"{r}\0{self(r)}\0".encode())
        return h.hexdigest()

    def save(self) -> None:
        if self.dirty:

            atomic_write_json(self.path, self.cache)
            self.dirty = False


def job_inputs(project, job: Job, hasher: Hasher) -> dict:
    """What a job's output is made from: file hashes, parameters, library version."""

    def rel(p):
        return Path(p).relative_to(project.root).as_posix()

    src, tgt = project.source, project.target
    scene, _ = parse_onto(project, job.onto)
    files = [project.clip_path(src, job.clip), project.track_path(src, job.clip),
             project.clip_path(tgt, scene), project.track_path(tgt, scene),
             project.model_path(src), project.model_path(tgt)]
    if job.method == "mean":
        files.append(project.pairs_path())
    else:
        files.append(project.mapping_path(job.method))
    digests = {rel(p): hasher(rel(p)) for p in files}
    for subject in (src, tgt):  # the annotated shapes set the lower-face ratios
        digests[f"annotations/{subject}/"] = hasher.tree(f"annotations/{subject}")
    inputs = {"files": digests, "params": job.params(), "version": __version__}
    # The project's eye setting changes the video as much as the files do; recorded only
    # when not the default, so the records of videos made before it existed stay current.
    eyes = eye_opening_for(project, job.method)
    if eyes != "mapped":
        inputs["settings"] = {"eye_opening": eyes}
    return inputs


def _out_path(root: Path, job: Job) -> Path:
    p = Path(job.out)
    return p if p.is_absolute() else Path(root) / p


def record_path(out: Path) -> Path:
    return out.parent / f".{out.name}{RECORD_SUFFIX}"


def _stale_temps(out: Path) -> list:
    return sorted(out.parent.glob(f".{out.name}.*.tmp")) if out.parent.is_dir() else []


def remove_stale_temps(out: Path) -> int:
    """Delete temporary files a killed writer of ``out`` left; returns how many."""
    n = 0
    for p in _stale_temps(out):
        try:
            p.unlink()
            n += 1
        except OSError:
            pass
    return n


def unrecorded_outputs(root, jobs) -> list:
    """Outputs of ``jobs`` that exist but that no batch made (no record beside them): a
    video exported by hand (``transfer``, the GUI's Export) under the batch's name.  A
    batch replaces them; a caller may ask first."""
    out = []
    for job in jobs:
        path = _out_path(Path(root), job)
        if path.is_file() and not record_path(path).exists():
            out.append(path)
    return out


def is_current(root: Path, job: Job, inputs: dict) -> bool:
    """True when ``job``'s output exists and its record matches ``inputs``."""
    out = _out_path(root, job)
    if not out.is_file():
        return False
    try:
        rec = json.loads(record_path(out).read_text())
    except (OSError, ValueError):
        return False
    return rec.get("inputs") == inputs and None not in inputs["files"].values()


# ---------------------------------------------------------------------------- tasks (run on workers)
def _row(job: Job, **kw) -> dict:
    row = {"job": job.id, "inputs": job.params(), "output": job.out, "frames": None, "fps": None,
           "seconds": None, "cpu_seconds": None, "status": "", "error": None, "worker": None}
    row.update(kw)
    return row


def track_task(root: str, subject: str, clip: str, algorithm=None) -> dict:
    """Fit one clip and store its track (a task: runs on a worker)."""

    t0 = time.perf_counter()
    try:
        project = Project.open(root)
        tracks = track_subject(project, subject, [clip], algorithm)
    except AamError as e:
        return {"subject": subject, "clip": clip, "status": "failed", "error": str(e), "pid": os.getpid()}
    t = tracks[clip]
    return {"subject": subject, "clip": clip, "status": "done", "error": None, "frames": int(t.n_frames),
            "lost": int(t.lost.sum()), "seconds": round(time.perf_counter() - t0, 3), "pid": os.getpid()}


class JobChannel:
    """A job's line to the client that follows the batch (made on the worker).

    Called as ``progress(done, total)`` by the transfer: at most every ``every``
    seconds (and on the last frame) it publishes ``{"job", "done", "total"}`` on the
    batch's topic and checks the batch's cancel event, raising
    :class:`aamcore.errors.Cancelled` once it is set.  Both cost a message to the
    scheduler, hence the throttle.
    """

    def __init__(self, topic: str, job_id: str, every: float = 0.25):
        from distributed import Event, get_worker

        self.topic, self.job_id, self.every = topic, job_id, every
        self.worker = get_worker()
        self.stop = Event(f"{topic}-cancel")
        self.last = -1.0

    def __call__(self, done, total) -> None:
        now = time.monotonic()
        if self.last >= 0 and now - self.last < self.every and done != total:
            return
        self.last = now
        self.worker.log_event(self.topic, {"job": self.job_id, "done": int(done),
                                           "total": None if total is None else int(total)})
        if self.stop.is_set():
            raise Cancelled()


def transfer_task(root: str, spec: dict, *after, channel=None) -> dict:
    """One transfer job (a task: runs on a worker).  ``after``: results of the track
    tasks it waited for; a failed one fails this job with its message.  ``channel``:
    the topic of :class:`JobChannel` (progress out, cancel in), or None."""
    job = Job(**spec)
    for dep in after:
        if dep and dep.get("status") == "failed":
            return _row(job, status="failed", error=dep["error"], worker=os.getpid())
    out = _out_path(Path(root), job)
    remove_stale_temps(out)  # an earlier attempt on a worker that died
    t0, c0 = time.perf_counter(), time.process_time()
    try:
        progress = JobChannel(channel, job.id) if channel else None
        if progress is not None:
            progress(0, None)  # running (and not cancelled before it started)
        project = Project.open(root)
        inputs = job_inputs(project, job, Hasher(project.root))  # tracks made just before are in
        r = transfer_clip(project, job.clip, out, job.onto, job.method, job.layout, job.landmarks,
                          progress=progress, allow_lost=job.allow_lost)
        atomic.atomic_write_json(record_path(out), {"job": job.id, "inputs": inputs,
                                                    "frames": r["frames"], "fps": r["fps"]})
    except Cancelled:
        return _row(job, status="cancelled", worker=os.getpid())
    except AamError as e:
        return _row(job, status="failed", error=str(e), seconds=round(time.perf_counter() - t0, 3),
                    worker=os.getpid())
    return _row(job, status="done", frames=r["frames"], fps=r["fps"], seconds=round(time.perf_counter() - t0, 3),
                cpu_seconds=round(time.process_time() - c0, 3), worker=os.getpid())


def noop_task(x):
    """A job that does nothing (the scheduling-overhead benchmark)."""
    return x


# ---------------------------------------------------------------------------- executor
def _import_distributed():
    try:
        import distributed
    except ImportError:
        raise AamError("batch work needs Dask: pip install 'aam-curator[distributed]' "
                       "(or 'dask[distributed]')") from None
    return distributed


def worker_config() -> dict:
    """Dask settings of the local cluster's workers.

    * No statistical profiler (it samples every thread's stack every 10 ms).
    * No ``MALLOC_TRIM_THRESHOLD_=65536``, which Dask's nanny sets by default so that
      freed memory goes back to the system at once: a transfer allocates and frees
      frame-sized arrays all the time, and with it the same job took about 35 % more
      CPU on a worker than in a plain process (measured: 0.95 vs 0.70 s per 75-frame
      job on its own thread; the plain process with the variable set was as slow).
      Memory stays flat without it: frames stream.
    """
    import dask

    env = dict(dask.config.get("distributed.nanny.pre-spawn-environ", {}) or {})
    env["MALLOC_TRIM_THRESHOLD_"] = None  # None: not set in the worker's environment
    return {"distributed.worker.profile.enabled": False, "distributed.nanny.pre-spawn-environ": env}


def local_cluster(n_workers: int, dashboard: bool = True):
    """A local cluster: ``n_workers`` processes of one thread each, on the loopback."""
    import logging

    import dask
    from distributed import LocalCluster

    with dask.config.set(worker_config()):  # nannies keep the config they were made with
        return LocalCluster(n_workers=n_workers, threads_per_worker=1, processes=True, host="127.0.0.1",
                            silence_logs=logging.ERROR, dashboard_address=":8787" if dashboard else None)


class Executor:
    """A Dask client: on a new local cluster, or connected to ``scheduler``.

    Parameters
    ----------
    workers : int, optional
        Local cluster size (default: one worker process per core).  Ignored with
        ``scheduler``.
    scheduler : str, optional
        Address of an existing scheduler (``tcp://host:8786``).
    client : distributed.Client, optional
        Use this client (not closed on exit): tests share one cluster.
    dashboard : bool
        Serve the local cluster's dashboard (when bokeh is installed).
    """

    def __init__(self, workers=None, scheduler=None, client=None, dashboard=True):
        self.workers, self.scheduler, self.client = workers, scheduler, client
        self.dashboard = dashboard
        self._own = client is None
        self.cluster = None

    def __enter__(self):
        if self.client is not None:
            return self
        _import_distributed()
        from distributed import Client

        if self.scheduler:
            try:
                self.client = Client(self.scheduler, timeout="20s")
            except (OSError, TimeoutError) as e:
                raise AamError(f"cannot reach the Dask scheduler at {self.scheduler} ({e})") from None
        else:
            n = int(self.workers or os.cpu_count() or 1)
            if n < 1:
                raise AamError(f"--workers must be at least 1, got {n}")
            self.cluster = local_cluster(n, dashboard=self.dashboard)
            self.client = Client(self.cluster)
        return self

    def __exit__(self, *exc):
        if self._own:
            for c in (self.client, self.cluster):
                if c is not None:
                    try:
                        c.close()
                    except Exception:
                        pass
        return False

    @property
    def dashboard_link(self):
        """The dashboard's address, or None when there is none (bokeh absent)."""
        try:
            services = self.client.scheduler_info().get("services", {})
        except Exception:
            return None
        return self.client.dashboard_link if "dashboard" in services else None

    def submit(self, fn, *args, key=None, retries=RETRIES, **kwargs):
        return self.client.submit(fn, *args, key=key, pure=False, retries=retries, **kwargs)

    def gather(self, futures, on_result=None, cancel=None):
        """Wait for ``{name: future}``; ``{name: result or exception}`` as they complete.

        With ``cancel`` (anything with ``is_set()``) it polls instead of blocking and
        returns early, with what has finished, once ``cancel`` is set.
        """
        from distributed import as_completed

        back = {f.key: name for name, f in futures.items()}
        out = {}

        def take(f):
            name = back[f.key]
            try:
                out[name] = f.result()
            except Exception as e:
                out[name] = e
            if on_result is not None:
                on_result(name, out[name])

        ac = as_completed(list(futures.values()))
        if cancel is None:
            for f in ac:
                take(f)
            return out
        while not ac.is_empty() and not cancel.is_set():
            if ac.has_ready():
                for f in ac.next_batch(block=False):
                    take(f)
            else:
                time.sleep(0.05)
        return out


def _key(prefix: str, name: str) -> str:
    import uuid

    return f"{prefix}-{name}-{uuid.uuid4().hex[:8]}"


def _error_text(e: BaseException) -> str:
    if isinstance(e, AamError):
        return str(e)
    name = type(e).__name__
    if name == "KilledWorker":
        return "its worker died too many times (distributed.scheduler.allowed-failures)"
    return f"{name}: {e}"


# ---------------------------------------------------------------------------- the batch
def run_batch(project, jobs, *, workers=None, scheduler=None, client=None, progress=None, log=None,
              force=False, dashboard=True, on_job=None, cancel=None) -> dict:
    """Run transfer jobs on Dask; skip the current ones; write ``exports/batch.json`` and ``.csv``.

    Parameters
    ----------
    project : Project
    jobs : list of Job
    workers, scheduler, client, dashboard
        As :class:`Executor`.
    progress : callable, optional
        ``progress(done, total)`` as jobs finish (skipped ones count at once).
    log : callable, optional
        ``log(message)``: the dashboard address, each failure.
    force : bool
        Run every job even when its output is current.
    on_job : callable, optional
        ``on_job(job_id, status, info)`` for each change of a job: ``"queued"`` and
        ``"skipped"`` (info: its row) before anything runs, ``"running"`` (info:
        ``{"done": frames, "total": frames or None}``, a few times a second) while a
        worker transfers it, then its final status, ``"done"``, ``"failed"`` or
        ``"cancelled"``, with its row of the table.  ``"running"`` comes from Dask's
        client thread, the rest from the caller's; nothing comes after a final status.
    cancel : threading.Event, optional
        Set it (from any thread) to stop the batch: jobs not started never run,
        running ones stop at their next frame and delete their temporary file.
        The table is written (the unfinished jobs ``"cancelled"``), then
        :class:`aamcore.errors.Cancelled` is raised.

    Returns
    -------
    dict
        ``jobs`` (rows of the results table), ``done``, ``skipped``, ``failed`` (names),
        ``seconds``, ``dashboard``, ``workers``.
    """

    say = log or (lambda m: None)
    tell = on_job or (lambda job_id, status, info: None)
    t0 = time.perf_counter()
    root = Path(project.root)
    hasher = Hasher(root)
    rows, todo = {}, []
    for job in jobs:
        inputs = job_inputs(project, job, hasher)
        if not force and is_current(root, job, inputs):
            rec = json.loads(record_path(_out_path(root, job)).read_text())
            rows[job.id] = _row(job, status="skipped", frames=rec.get("frames"), fps=rec.get("fps"), seconds=0.0)
        else:
            todo.append(job)
    hasher.save()
    for job in jobs:
        tell(job.id, rows[job.id]["status"] if job.id in rows else "queued", rows.get(job.id) or _row(job))
    total = len(jobs)
    dash, n_workers = None, 0
    # The project's work lock for the whole run: a worker's Project.open sweeps stale
    # temporary files only when nobody holds it, so it never deletes a video another
    # worker is writing; the write lock stays free for the editor's saves meanwhile.
    with project.working("batch"):
        try:
            report(progress, len(rows), total)
            dash, n_workers = _run_todo(project, todo, rows, total, workers, scheduler, client, dashboard,
                                        progress, say, on_job, cancel)
        except Cancelled:
            cancelled = True
        else:
            cancelled = False
        finally:  # nothing half-written stays behind, whatever happened to the workers (or to us)
            for job in jobs:
                remove_stale_temps(_out_path(root, job))
    for job in jobs:
        if job.id not in rows:  # cancelled before it finished
            rows[job.id] = _row(job, status="cancelled")
            tell(job.id, "cancelled", rows[job.id])
    table = [rows[j.id] for j in jobs]
    failed = [r["job"] for r in table if r["status"] == "failed"]
    result = {"jobs": table, "done": sum(r["status"] == "done" for r in table),
              "skipped": sum(r["status"] == "skipped" for r in table), "failed": failed,
              "seconds": round(time.perf_counter() - t0, 3), "dashboard": dash, "workers": n_workers}
    write_table(project, table)
    if cancelled:
        n = sum(r["status"] == "cancelled" for r in table)
        raise Cancelled(f"batch cancelled: {n} of {total} jobs not done")
    return result


def _run_todo(project, todo, rows, total, workers, scheduler, client, dashboard, progress, say, on_job=None,
              cancel=None):

    root = Path(project.root).resolve()  # workers elsewhere have another working directory
    dash, n_workers = None, 0
    if todo:
        with Executor(workers, scheduler, client, dashboard) as ex:
            dash = ex.dashboard_link
            if dash:
                say(f"Dask dashboard: {dash}")
            n_workers = len(ex.client.scheduler_info().get("workers", {}))
            # A clip without a track is tracked once, before the jobs that need it.
            tracks = {}
            for job in todo:
                for subject, clip in ((project.source, job.clip), (project.target, parse_onto(project, job.onto)[0])):
                    if (subject, clip) not in tracks and not project.track_path(subject, clip).exists():
                        tracks[(subject, clip)] = ex.submit(track_task, str(root), subject, clip,
                                                            key=_key("track", f"{subject}.{clip}"))
            # Followed or cancellable: the jobs talk to us on a topic of their own.
            topic = _key("batch", "events") if (on_job or cancel) else None
            lock = threading.Lock()  # events arrive on Dask's thread, results on ours
            started: set = set()

            def event(ev):
                msg = ev[1]
                with lock:
                    if msg.get("job") in rows:
                        return  # a late event of a finished job
                    started.add(msg.get("job"))
                    if on_job is not None:
                        on_job(msg["job"], "running", {"done": msg["done"], "total": msg["total"]})

            if topic:
                ex.client.subscribe_topic(topic, event)
            futures = {}
            for job in todo:
                deps = [tracks[k] for k in ((project.source, job.clip),
                                            (project.target, parse_onto(project, job.onto)[0])) if k in tracks]
                futures[job.id] = ex.submit(transfer_task, str(root), asdict(job), *deps,
                                            key=_key("transfer", job.id), channel=topic)
            by_id = {j.id: j for j in todo}

            def finished(name, res):
                if isinstance(res, BaseException):
                    res = _row(by_id[name], status="failed", error=_error_text(res))
                with lock:
                    rows[name] = res
                if res["status"] == "failed":
                    say(f"job {name} failed: {res['error']}")
                if on_job is not None:
                    on_job(name, res["status"], res)
                report(progress, len(rows), total)

            try:
                ex.gather(futures, finished, cancel)
                if cancel is not None and cancel.is_set():
                    raise Cancelled()
            except Cancelled:  # from ``cancel`` or from ``progress``
                _stop(ex, topic, futures, tracks, started, rows, lock, finished)
                raise
            finally:
                if topic:
                    ex.client.unsubscribe_topic(topic)
    return dash, n_workers


#: Longest wait for the running jobs of a cancelled batch to stop (they stop at their next frame).
STOP_TIMEOUT = 60.0


def _stop(ex, topic, futures, tracks, started, rows, lock, finished) -> None:
    """Cancel a batch: no new job starts, running ones stop at their next frame."""
    from distributed import Event, wait

    if topic:
        Event(f"{topic}-cancel", client=ex.client).set()  # before any future is let go
    with lock:
        running = {n: f for n, f in futures.items() if n in started and n not in rows}
        idle = [f for n, f in futures.items() if n not in started and n not in rows]
    # Not a finished track: cancelling a future cancels the tasks that depend on it,
    # and a running job depends on its (finished) tracks.
    ex.client.cancel(idle + [t for t in tracks.values() if not t.done()])
    # A running job's thread cannot be stopped from outside: wait for it to see the
    # event and return (its writer deletes the temporary file on the way out).
    try:
        wait(list(running.values()), timeout=STOP_TIMEOUT)
    except Exception:  # TimeoutError, or one was cancelled after all: marked cancelled below
        pass
    for name, f in running.items():
        if f.done() and name not in rows:
            try:
                res = f.result()
            except Exception as e:
                res = e
            try:
                finished(name, res)
            except Cancelled:  # a ``progress`` that cancelled says so again: it is
                pass


CSV_FIELDS = ("job", "clip", "onto", "method", "layout", "output", "frames", "fps", "seconds", "cpu_seconds",
              "status", "error")


def write_table(project, table) -> None:
    """``exports/batch.json`` (the rows as they are) and ``exports/batch.csv`` (inputs flattened)."""

    exports = Path(project.root) / "exports"
    atomic_write_json(exports / "batch.json", {"jobs": table})
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=CSV_FIELDS, extrasaction="ignore", lineterminator="\n")
    w.writeheader()
    for r in table:
        w.writerow({**r, **{k: r["inputs"].get(k) for k in ("clip", "onto", "method", "layout")}})
    atomic_write_text(exports / "batch.csv", buf.getvalue())


def track_many(project, items, algorithm=None, *, workers=None, scheduler=None, client=None, progress=None,
               log=None) -> dict:
    """Track many ``(subject, clip)`` on the batch executor: ``{(subject, clip): result}``."""

    say = log or (lambda m: None)
    items = list(items)
    out: dict = {}
    with project.writing("track"), Executor(workers, scheduler, client) as ex:  # lock: see run_batch
        if ex.dashboard_link:
            say(f"Dask dashboard: {ex.dashboard_link}")
        futures = {it: ex.submit(track_task, str(Path(project.root).resolve()), it[0], it[1], algorithm,
                                 key=_key("track", f"{it[0]}.{it[1]}")) for it in items}

        def finished(name, res):
            if isinstance(res, BaseException):
                res = {"subject": name[0], "clip": name[1], "status": "failed", "error": _error_text(res)}
            out[name] = res
            report(progress, len(out), len(items))

        ex.gather(futures, finished)
    return out


