"""Benchmark: speed of transfer with export, side by side with another checkout (issue 17).

    .venv/bin/python benchmarks/transfer_speed.py PROJECT [--other ROOT OTHER_PROJECT] [--repeats 5] [--json]

For each checkout (this one, and ``--other`` if given, e.g. a clone of the main branch with
its own copy of the demo project run through ``aamcore run``), alternating run by run so a
shared machine's load falls on both alike, on both unseen demo clips:

- ``cli_wall``: wall clock of the ``aamcore transfer`` command itself (a new process:
  start-up, imports, loading the two models and the mapping, the stored track, the frame
  loop, H.264 + AAC export); frames/s = 75 / wall.
- ``stored``: ``pipeline.transfer_clip`` in-process on the stored track (``transfer_fps``:
  the frame loop and export only).
- ``refit``: ``pipeline.transfer_clip(refit=True, algorithm="fast")``: fits every source
  frame again first, what ``aamcore evaluate`` reports as ``transfer_fps``.

Prints medians, their ratio (this / other) and the load average before and after.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
CLIPS = ("bbaf2n", "lrbr4n")
INPROC = r"""
import json, sys, tempfile
from pathlib import Path
from aamcore.project.project import Project
from aamcore.steps import transfer as pipeline
P = Project.open(sys.argv[1]); out = {}
with tempfile.TemporaryDirectory() as d:
    for clip in sys.argv[2:]:
        a = pipeline.transfer_clip(P, clip, Path(d) / "a.mp4", method="sparse")
        b = pipeline.transfer_clip(P, clip, Path(d) / "b.mp4", method="sparse", refit=True, algorithm="fast")
        out[clip] = {"stored": a["transfer_fps"], "refit": b["transfer_fps"]}
print(json.dumps(out))
"""


def run(root, project, clip, tmp):
    env = dict(os.environ, PYTHONPATH=str(root))
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "aamcore", "transfer", str(project), "--clip", clip,
                    "--out", str(Path(tmp) / f"{clip}.mp4")], env=env, check=True, capture_output=True)
    wall = time.perf_counter() - t0
    r = subprocess.run([sys.executable, "-c", INPROC, str(project), clip], env=env, check=True,
                       capture_output=True, text=True)
    return wall, json.loads(r.stdout)[clip]


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("project")
    ap.add_argument("--other", nargs=2, metavar=("ROOT", "PROJECT"))
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    sides = {"this": (ROOT, Path(a.project))}
    if a.other:
        sides["other"] = (Path(a.other[0]), Path(a.other[1]))
    res = {s: {c: {"cli_wall": [], "stored": [], "refit": []} for c in CLIPS} for s in sides}
    load0 = os.getloadavg()
    with tempfile.TemporaryDirectory() as tmp:
        for k in range(a.repeats):
            for s, (root, proj) in (sides.items() if k % 2 == 0 else reversed(list(sides.items()))):
                for c in CLIPS:
                    wall, fps = run(root, proj, c, tmp)
                    res[s][c]["cli_wall"].append(round(wall, 3))
                    res[s][c]["stored"].append(fps["stored"])
                    res[s][c]["refit"].append(fps["refit"])
            print(f"round {k + 1}/{a.repeats} done, load {os.getloadavg()[0]:.1f}", file=sys.stderr)
    summary = {}
    for s in sides:
        summary[s] = {}
        for c in CLIPS:
            r = res[s][c]
            summary[s][c] = {"cli_fps": round(75 / float(np.median(r["cli_wall"])), 2),
                             "stored_fps": float(np.median(r["stored"])), "refit_fps": float(np.median(r["refit"]))}
    if "other" in sides:
        summary["ratio_this_over_other"] = {
            c: {k: round(summary["this"][c][k] / summary["other"][c][k], 2) for k in summary["this"][c]} for c in CLIPS}
    out = {"runs": res, "median": summary, "load_average_start": load0, "load_average_end": os.getloadavg()}
    print(json.dumps(out, indent=1) if a.json else json.dumps(summary, indent=1))


if __name__ == "__main__":
    main()
