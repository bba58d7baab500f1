"""Results files with provenance: ``benchmarks/results/<benchmark>.json``.

Every benchmark does::

    run = Run("ssim_matrix")          # at start: load average, time, command line
    ...                               # the measurement
    run.finish(result, save=args.save, print_json=args.json)

``finish`` adds the provenance (git commit and whether the tree was dirty, the exact
command line, UTC time, CPU count and model, load average before and after, Python and
library versions, BLAS threading and ``OPENBLAS_CORETYPE``) and, with ``save``, writes
``{"benchmark", "provenance", "result"}`` atomically (temporary file in the same folder,
fsync, rename), so a results file is either the old one or the new one, never half of
one.  With ``print_json`` the same object goes to stdout.

Only the standard library at import time (numpy-free), so any benchmark can import it
first; library versions are read from the installed distributions' metadata.
"""

from __future__ import annotations

import json
import math
import os
import platform
import shlex
import subprocess
import sys
import time
from importlib import metadata
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
RESULTS = HERE / "results"

#: Distributions whose versions every result records (first installed name wins).
LIBRARIES = {
    "numpy": ("numpy",),
    "scipy": ("scipy",),
    "opencv": ("opencv-contrib-python-headless", "opencv-python-headless",
               "opencv-contrib-python", "opencv-python"),
    "scikit-image": ("scikit-image",),
    "scikit-learn": ("scikit-learn",),
    "av": ("av",),
    "threadpoolctl": ("threadpoolctl",),
    "aam-curator": ("aam-curator",),
}
ENV_VARS = ("OPENBLAS_CORETYPE", "OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS",
            "PYTHONHASHSEED", "QT_QPA_PLATFORM")


def add_arguments(ap) -> None:
    """The two options every benchmark has: ``--json`` and ``--save``."""
    ap.add_argument("--json", action="store_true",
                    help="print the result with its provenance as one JSON object on stdout")
    ap.add_argument("--save", action="store_true",
                    help="write benchmarks/results/<benchmark>.json (atomically)")


def load_average() -> list | None:
    try:
        return [round(x, 2) for x in os.getloadavg()]
    except (AttributeError, OSError):
        return None


def _version(names) -> str | None:
    for n in names:
        try:
            return metadata.version(n)
        except metadata.PackageNotFoundError:
            continue
    return None


def versions(extra=()) -> dict:
    """Python and library versions (None: not installed)."""
    out = {"python": platform.python_version()}
    for key, names in LIBRARIES.items():
        out[key] = _version(names)
    for name in extra:
        out[name] = _version((name,))
    return out


def _git(*args) -> str | None:
    try:
        p = subprocess.run(["git", *args], cwd=ROOT, capture_output=True, text=True, timeout=30)
    except (OSError, subprocess.TimeoutExpired):
        return None
    return p.stdout if p.returncode == 0 else None


def git_state() -> dict:
    """HEAD and the uncommitted changes of the working tree (other engineers share it)."""
    head = _git("rev-parse", "HEAD")
    status = _git("status", "--porcelain", "--untracked-files=no") or ""
    paths = [ln[3:] for ln in status.splitlines() if ln.strip()]
    code = [p for p in paths if p.startswith(("aamcore/", "curator_gui/", "benchmarks/"))
            and not p.startswith("benchmarks/results/")]
    return {
        "commit": head.strip() if head else None,
        "dirty": bool(paths),
        # Uncommitted changes to code a benchmark runs: the numbers are then of HEAD plus these.
        "uncommitted_code": code[:100],
        "uncommitted_other": len(paths) - len(code),
    }


def cpu_model() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            for ln in f:
                if ln.startswith("model name"):
                    return ln.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def blas_info() -> list | None:
    """The BLAS / OpenMP pools threadpoolctl sees in this process (after numpy loaded)."""
    if "numpy" not in sys.modules:
        return None
    try:
        from threadpoolctl import threadpool_info
    except ImportError:
        return None
    return [{k: d.get(k) for k in ("internal_api", "version", "num_threads", "architecture")}
            for d in threadpool_info()]


def _clean(x):
    """JSON-safe: numpy scalars and arrays to Python, NaN / inf to None, tuples to lists."""
    if isinstance(x, dict):
        return {str(k): _clean(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_clean(v) for v in x]
    if isinstance(x, Path):
        return str(x)
    if hasattr(x, "tolist") and not isinstance(x, (str, bytes)):  # numpy scalar or array
        return _clean(x.tolist())
    if isinstance(x, float):
        return x if math.isfinite(x) else None
    return x


def atomic_write_json(path: Path, obj, indent=1) -> None:
    """``obj`` as strict JSON (NaN -> null) written atomically, by the library's own writer."""
    if str(ROOT) not in sys.path:
        sys.path.insert(0, str(ROOT))
    from aamcore.io.atomic import atomic_write_text

    atomic_write_text(path, json.dumps(_clean(obj), indent=indent, allow_nan=False) + "\n")


class Run:
    """One benchmark run: provenance taken at start and at the end."""

    def __init__(self, benchmark: str, argv=None):
        self.benchmark = benchmark
        argv = list(sys.argv if argv is None else argv)
        try:
            argv[0] = os.path.relpath(os.path.abspath(argv[0]), ROOT)
        except (IndexError, ValueError):
            pass
        try:
            exe = os.path.relpath(sys.executable, ROOT)
        except ValueError:
            exe = sys.executable
        self.command = shlex.join([exe, *argv])
        self.started_utc = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
        self._t0 = time.time()
        self.load_start = load_average()
        self.git = git_state()

    def provenance(self, extra_versions=(), versions_override=None) -> dict:
        v = versions(extra_versions)
        v.update(versions_override or {})
        return {
            "command": self.command,
            "cwd_relative_to_repo": os.path.relpath(os.getcwd(), ROOT),
            "git": self.git,
            "started_utc": self.started_utc,
            "finished_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
            "wall_s": round(time.time() - self._t0, 1),
            "cpu_count": os.cpu_count(),
            "cpu_model": cpu_model(),
            "load_average_1_5_15_start": self.load_start,
            "load_average_1_5_15_end": load_average(),
            "platform": platform.platform(),
            "versions": v,
            "env": {k: os.environ.get(k) for k in ENV_VARS if os.environ.get(k) is not None},
            "OPENBLAS_CORETYPE": os.environ.get("OPENBLAS_CORETYPE"),
            "blas": blas_info(),
        }

    def finish(self, result: dict, *, save: bool, print_json: bool, extra_versions=(),
               versions_override=None, path: Path | None = None) -> dict:
        doc = {"benchmark": self.benchmark,
               "provenance": self.provenance(extra_versions, versions_override),
               "result": result}
        doc = _clean(doc)
        if save:
            target = path or RESULTS / f"{self.benchmark}.json"
            atomic_write_json(target, doc)
            print(f"[{self.benchmark}] wrote {os.path.relpath(target, ROOT)}", file=sys.stderr)
        if print_json:
            print(json.dumps(doc, indent=1, allow_nan=False))
        return doc
