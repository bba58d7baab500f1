"""Benchmark: ``aamcore run`` then ``aamcore evaluate --json`` on a fresh copy of the demo project.

What ``make demo`` does (``scripts/run_demo.py``), timed, followed by the tool's own
measures.  The copy goes to a temporary folder (``projects/demo`` is never touched) and
is removed afterwards (``--keep`` keeps it).  Both commands run as subprocesses with this
interpreter (``python -m aamcore``) and the environment of this process.

The result holds the wall time of each command, the exported videos (frames, size) and
the whole ``evaluate --json`` object, so every README number of the form "``aamcore
evaluate --json``" can be checked against ``benchmarks/results/demo_evaluate.json``.

Usage: python benchmarks/demo_evaluate.py [--json] [--save] [--keep] [--variant NAME]

``--variant NAME`` saves to ``benchmarks/results/demo_evaluate_NAME.json`` instead (e.g. a
run under ``OPENBLAS_NUM_THREADS=1``: the environment is in the provenance).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(HERE))

import _data as D  # noqa: E402
import _results  # noqa: E402


def aamcore(*args, capture=True):
    t0, c0 = time.perf_counter(), os.times()
    p = subprocess.run([sys.executable, "-m", "aamcore", *args], capture_output=capture, text=True, cwd=ROOT)
    dt, c1 = time.perf_counter() - t0, os.times()
    if p.returncode != 0:
        sys.stderr.write(p.stderr or "")
        raise SystemExit(f"aamcore {' '.join(args)} failed (exit {p.returncode})")
    cpu = (c1.children_user - c0.children_user) + (c1.children_system - c0.children_system)
    return p, dt, cpu


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    _results.add_arguments(ap)
    ap.add_argument("--project", type=Path, default=D.DEMO)
    ap.add_argument("--keep", action="store_true", help="keep the temporary project (path on stderr)")
    ap.add_argument("--variant", help="save as demo_evaluate_VARIANT.json")
    args = ap.parse_args(argv)
    run = _results.Run("demo_evaluate" + (f"_{args.variant}" if args.variant else ""))
    tmp = Path(tempfile.mkdtemp(prefix="demo-evaluate-"))
    proj = tmp / "demo"
    try:
        shutil.copytree(args.project, proj, symlinks=False)
        load0 = _results.load_average()
        p_run, t_run, c_run = aamcore("run", str(proj))
        load1 = _results.load_average()
        p_ev, t_ev, c_ev = aamcore("evaluate", str(proj), "--json")
        load2 = _results.load_average()
        evaluation = json.loads(p_ev.stdout)
        from aamcore.io.video.reader import probe

        exports = {}
        for f in sorted((proj / "exports").glob("**/*.mp4")):
            info = probe(f)
            exports[str(f.relative_to(proj))] = {"frames": info.n_frames, "fps": float(info.fps),
                                                 "size": [info.width, info.height], "has_audio": info.has_audio,
                                                 "bytes": f.stat().st_size}
        tracks = sorted(str(f.relative_to(proj)) for f in (proj / "tracks").glob("**/*.npz"))
        result = {
            "project": os.path.relpath(args.project, ROOT),
            "run": {"command": "python -m aamcore run <copy>", "wall_s": round(t_run, 2),
                    "cpu_s": round(c_run, 2), "load_average_1_5_15": {"before": load0, "after": load1},
                    "stdout": p_run.stdout.strip().splitlines()},
            "evaluate": {"command": "python -m aamcore evaluate <copy> --json", "wall_s": round(t_ev, 2),
                         "cpu_s": round(c_ev, 2), "load_average_1_5_15": {"before": load1, "after": load2}},
            "tracks": tracks,
            "exports": exports,
            "evaluation": evaluation,
        }
    finally:
        if args.keep:
            print(f"[demo_evaluate] project kept at {proj}", file=sys.stderr)
        else:
            shutil.rmtree(tmp, ignore_errors=True)
    run.finish(result, save=args.save, print_json=args.json)
    if not args.json:
        print(json.dumps({k: result[k] for k in ("run", "evaluate")}, indent=1))
        print(json.dumps(result["evaluation"], indent=1))


if __name__ == "__main__":
    main()
