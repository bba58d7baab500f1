"""Benchmark: CPU time of the ``aamcore transfer`` command, side by side with another checkout.

    .venv/bin/python benchmarks/transfer_cpu.py PROJECT --other ROOT OTHER_PROJECT [--repeats 7] [--save] [--json]

``PROJECT`` and ``OTHER_PROJECT`` are copies of ``projects/demo`` run through ``aamcore run``
by their own checkout (this one, and ``ROOT``, e.g. a clone of main), so each has the models
its checkout writes.  For both unseen demo clips, repeatedly and alternating which checkout
goes first, the whole command runs in a new process (start-up, imports, loading the two
models and the mapping, the stored track, the frame loop, H.264 + AAC export);
``resource.getrusage(RUSAGE_CHILDREN)`` gives its CPU time (user + system, every thread),
which a loaded shared machine inflates far less than the wall clock.  Reports medians,
frames/s by CPU time (75 frames / CPU s) and by wall, and the ratio this / other.

Python writes bytecode caches as an installed package has them: a set
``PYTHONDONTWRITEBYTECODE`` is removed from the children's environment (with it every
start-up compiles ~270 modules again, ~0.25 s CPU that no user pays).
"""

from __future__ import annotations

import argparse
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(HERE))

import _results  # noqa: E402

CLIPS = ("bbaf2n", "lrbr4n")


def one(root, project, clip, out):
    env = dict(os.environ, PYTHONPATH=str(root))
    env.pop("PYTHONDONTWRITEBYTECODE", None)
    r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "aamcore", "transfer", str(project), "--clip", clip, "--out", str(out),
                    "--overwrite"], env=env, cwd=tempfile.gettempdir(), check=True, capture_output=True)
    wall = time.perf_counter() - t0
    r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r1.ru_utime - r0.ru_utime + r1.ru_stime - r0.ru_stime, wall


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    _results.add_arguments(ap)
    ap.add_argument("project")
    ap.add_argument("--other", nargs=2, metavar=("ROOT", "PROJECT"), required=True)
    ap.add_argument("--repeats", type=int, default=7)
    args = ap.parse_args(argv)
    run = _results.Run("transfer_cpu", argv)
    import numpy as np

    sides = {"this": (ROOT, Path(args.project)), "other": (Path(args.other[0]), Path(args.other[1]))}
    runs: dict = {k: {c: [] for c in CLIPS} for k in sides}
    with tempfile.TemporaryDirectory() as d:
        for k, (root, proj) in sides.items():  # warm-up: bytecode caches, page cache
            one(root, proj, CLIPS[0], Path(d) / f"{k}.mp4")
        for i in range(args.repeats):
            for clip in CLIPS:
                order = list(sides) if i % 2 == 0 else list(sides)[::-1]
                for k in order:
                    root, proj = sides[k]
                    runs[k][clip].append(one(root, proj, clip, Path(d) / f"{k}_{clip}.mp4"))
    n = 75
    med = {k: {c: {"cpu_s": round(float(np.median([r[0] for r in v])), 3),
                   "wall_s": round(float(np.median([r[1] for r in v])), 3)} for c, v in runs[k].items()}
           for k in sides}
    for k in sides:
        for c in CLIPS:
            med[k][c]["fps_cpu"] = round(n / med[k][c]["cpu_s"], 1)
            med[k][c]["fps_wall"] = round(n / med[k][c]["wall_s"], 1)
    result = {"this": str(sides["this"][1]), "other": [str(p) for p in sides["other"]],
              "runs": {k: {c: [[round(a, 3), round(b, 3)] for a, b in v] for c, v in runs[k].items()} for k in sides},
              "median": med,
              "ratio_cpu": {c: round(med["this"][c]["cpu_s"] / med["other"][c]["cpu_s"], 3) for c in CLIPS}}
    run.finish(result, save=args.save, print_json=args.json)
    if not args.json:
        for k in sides:
            print(k, med[k])
        print("CPU ratio this / other:", result["ratio_cpu"])
    return 0


if __name__ == "__main__":
    sys.exit(main())
