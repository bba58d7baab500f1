"""How far the wild benchmark's reference landmarks are from themselves (issue 13).

The wild clips' reference landmarks were made by dlib's 68-point predictor. This runs the
same landmarker, as the reference was made (``_dlib_side.py``), on each clip with one grey
level of Gaussian noise added to every frame (two seeds), and scores what it finds against
the reference exactly as ``wild.py`` scores a track: NME over the frames that are not
annotated (every 10th is), mean / p95 / max and frames over 0.06, and per face part
(jaw, brows, nose, eyes, mouth: mean point error over the outer-eye-corner distance).
Invisible noise moving the reference by that much is the floor of what the NME can tell
apart: a track is measured against a reference that is itself this uncertain.

With ``--tracks DIR`` (the projects ``wild.py --keep DIR`` left), each clip's SIC track is
broken down by face part too, beside the floor.

    .venv/bin/python benchmarks/reference_floor.py [--clips d9,d12] [--tracks DIR] [--json] [--save]

dlib runs in the landmarker's own venv (``benchmarks/.quality-venv``, created by
``transfer_quality.ensure_venv``; its predictor is licensed for non-commercial use only,
a benchmark-only dependency). About 20 s per clip and seed on the 2-core machine.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(HERE))

import _results  # noqa: E402
from aamcore.fitting.measures import OUTER_EYE_CORNERS, nme  # noqa: E402
from transfer_quality import VENV_PY, ensure_venv  # noqa: E402
from wild import STEP, WILD, WILD_CLIPS, reference_points  # noqa: E402

#: iBUG 68 face parts (0-based point indices).
PARTS = {"jaw": range(0, 17), "brows": range(17, 27), "nose": range(27, 36),
         "eyes": range(36, 48), "mouth": range(48, 68)}
SEEDS = (1, 2)


def scores(points: np.ndarray, ref: np.ndarray) -> dict:
    """``wild.py``'s NME summary of ``points`` against ``ref`` over the non-annotated
    frames, and the mean point error of each face part (outer-eye-corner units)."""
    keep = np.arange(len(ref)) % STEP != 0
    e = nme(points[keep], ref[keep])
    ok = np.isfinite(e)
    a, b = OUTER_EYE_CORNERS
    iod = np.linalg.norm(ref[keep, a] - ref[keep, b], axis=-1)
    d = np.linalg.norm(points[keep] - ref[keep], axis=-1) / iod[:, None]
    return {"frames": int(ok.sum()), "missing": int((~ok).sum()),
            "nme_mean": float(e[ok].mean()), "nme_p95": float(np.percentile(e[ok], 95)),
            "nme_max": float(e[ok].max()), "over_006": int((e[ok] > 0.06).sum()),
            "parts": {k: float(np.nanmean(d[:, list(v)])) for k, v in PARTS.items()}}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    _results.add_arguments(ap)
    ap.add_argument("--clips", default=",".join(WILD_CLIPS))
    ap.add_argument("--tracks", metavar="DIR", help="projects left by wild.py --keep DIR")
    args = ap.parse_args(argv)
    run = _results.Run("reference_floor", argv)
    clips = [c for c in args.clips.split(",") if c]
    ensure_venv()
    res = {"seeds": list(SEEDS), "clips": {}}
    with tempfile.TemporaryDirectory(prefix="floor_") as tmp:
        for clip in clips:
            print(f"[floor] {clip} ...", file=sys.stderr, flush=True)
            ref = reference_points(WILD / f"{clip}.landmarks.json")
            out = Path(tmp) / f"{clip}.npz"
            videos = [f"{WILD / clip}.mp4@{s}" for s in SEEDS]
            subprocess.run([str(VENV_PY), str(HERE / "_dlib_side.py"), str(out), *videos], check=True)
            with np.load(out) as z:
                found = [z[str(i)] for i in range(len(SEEDS))]
            row = {f"dithered@{s}": scores(p, ref) for s, p in zip(SEEDS, found, strict=True)}
            row["seed_vs_seed"] = scores(found[0], found[1])
            if args.tracks:
                t = Path(args.tracks) / clip / "tracks" / "src" / f"{clip}.npz"
                if t.exists():
                    with np.load(t) as z:
                        row["track"] = scores(z["points"], ref)
            res["clips"][clip] = row
    run.finish(res, save=args.save, print_json=args.json)
    if not args.json:
        print(f"{'clip':5s} {'what':14s} {'mean':>7s} {'p95':>7s} {'max':>7s} {'>.06':>5s}  "
              + " ".join(f"{k:>6s}" for k in PARTS))
        for clip, row in res["clips"].items():
            for what, s in row.items():
                print(f"{clip:5s} {what:14s} {s['nme_mean']:7.4f} {s['nme_p95']:7.4f} {s['nme_max']:7.4f} "
                      f"{s['over_006']:5d}  " + " ".join(f"{v:6.4f}" for v in s["parts"].values()))


if __name__ == "__main__":
    main()
