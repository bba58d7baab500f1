"""Wild-footage benchmark (issue 13): the user's path through the CLI on real clips.

For every clip in ``../shared/data/wild`` (and GRID s1 from the bundled demo project):

1. ``aamcore init`` a fresh project (source = the clip; the target subject is the same
   file, never built),
2. ``aamcore import-landmarks`` every 10th frame of the reference JSON as annotations and
   the whole JSON as ``--reference``,
3. ``aamcore build``, ``aamcore track`` (SIC, then the fast fitter into a copy),
4. ``aamcore evaluate --json``,

and reports per clip: NME mean / p95 / max over the frames that are not annotations,
the fraction of frames flagged lost, frames over 0.06 not flagged lost, and the SIC and
fast tracking rates (frames/s, measured by ``track``).  GRID s1 uses the demo protocol:
``projects/demo`` is already annotated; it is copied, built and tracked the same way.

    python benchmarks/wild.py --json > benchmarks/out/wild.json
    python benchmarks/wild.py --clips d12,d9          # a subset, a table

Needs ``../shared/data`` (or ``AAM_SHARED_DATA``).  Runs the CLI of the ``aamcore``
importable from this checkout (``PYTHONPATH`` is set to the repository root).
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

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _results
from _data import SHARED_DATA  # the benchmarks' one data locator (../shared/data or $AAM_SHARED_DATA)

ROOT = Path(__file__).resolve().parent.parent
WILD = SHARED_DATA / "wild"
WILD_CLIPS = ("d0", "d3", "d9", "d12", "d18", "d19", "s18")
STEP = 10


def cli(*args, json_out=False):
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    cmd = [sys.executable, "-m", "aamcore", *map(str, args)] + (["--json"] if json_out else [])
    r = subprocess.run(cmd, env=env, capture_output=True, text=True)
    if r.returncode:
        raise RuntimeError(f"{' '.join(cmd)} failed:\n{r.stderr[-3000:]}")
    return json.loads(r.stdout) if json_out else None


def per_frame(project: Path, subject: str, clip: str, ref_points: np.ndarray) -> dict:
    sys.path.insert(0, str(ROOT))
    from aamcore.fitting.measures import nme

    t = np.load(project / "tracks" / subject / f"{clip}.npz") if (project / "tracks").exists() else None
    if t is None:
        cand = list(project.rglob(f"{clip}.npz"))
        cand = [c for c in cand if "track" in str(c)]
        t = np.load(cand[0])
    keep = ~t["annotated"].astype(bool)
    e = nme(t["points"][keep], ref_points[keep])
    lost = t["lost"].astype(bool)[keep]
    return {"frames": int(keep.sum()), "nme_mean": float(np.nanmean(e)), "nme_median": float(np.nanmedian(e)),
            "nme_p95": float(np.nanpercentile(e, 95)), "nme_max": float(np.nanmax(e)),
            "lost_fraction": float(lost.mean()),
            "over_006_not_lost": int(((e > 0.06) & ~lost).sum()),
            "nme_mean_not_lost": float(np.nanmean(e[~lost])) if (~lost).any() else None,
            "fps": float(t["fps"]), "finite": bool(np.isfinite(t["points"]).all()),
            "errors": e}


def variants(algorithms, motions, features=("grey",)):
    """(key, algorithm, motion, features): the first motion and features keep the plain
    algorithm name; others are suffixed (``sic/flow``, ``sic/igo``)."""
    out = []
    for ft in features:
        for m in motions:
            for a in algorithms:
                key = a + ("" if m == motions[0] else f"/{m}") + ("" if ft == features[0] else f"/{ft}")
                out.append((key, a, m, ft))
    return out


def points_array(points: list) -> np.ndarray:
    """A landmark-track JSON's ``points`` list as ``(N, 68, 2)``; NaN for a frame without a face."""
    return np.array([p if p is not None else np.full((68, 2), np.nan) for p in points], dtype=np.float64)


def reference_points(landmarks: Path) -> np.ndarray:
    """:func:`points_array` of a landmark-track JSON file."""
    return points_array(json.loads(Path(landmarks).read_text())["points"])


def annotated_project(proj: Path, video: Path, landmarks: Path) -> None:
    """A new project at ``proj`` on one clip (source ``src``; the target is the same file,
    never built): every 10th frame of ``landmarks`` imported as annotations, all of it as
    the reference."""
    clip = Path(video).stem
    shutil.rmtree(proj, ignore_errors=True)
    cli("init", proj, "--source", "src", video, "--target", "tgt", video, "--link")
    cli("import-landmarks", proj, "--subject", "src", "--clip", clip, landmarks, "--frames", f"every:{STEP}")
    cli("import-landmarks", proj, "--subject", "src", "--clip", clip, landmarks, "--reference")


def run_wild(clip: str, work: Path, algorithms, motions=("flow",), features=("grey",)) -> dict:
    lm = WILD / f"{clip}.landmarks.json"
    ref = reference_points(lm)
    proj = work / clip
    annotated_project(proj, WILD / f"{clip}.mp4", lm)
    out = {"annotated": int(len(range(0, len(ref), STEP)))}
    built = None
    for key, algo, motion, ft in variants(algorithms, motions, features):
        if ft != built:
            t0 = time.perf_counter()
            cli("build", proj, "--subject", "src", "--features", ft)
            out["build_s" if ft == features[0] else f"build_s/{ft}"] = round(time.perf_counter() - t0, 2)
            built = ft
        cli("track", proj, "--subject", "src", "--algorithm", algo, "--motion", motion)
        if key == algorithms[0]:
            ev = cli("evaluate", proj, json_out=True)
            out["evaluate_fit"] = ev["subjects"]["src"]["fit"]
        out[key] = per_frame(proj, "src", clip, ref)
        out[key].pop("errors")
    return out


def run_grid(work: Path, algorithms, motions=("flow",), features=("grey",)) -> dict:
    proj = work / "grid_s1"
    shutil.rmtree(proj, ignore_errors=True)
    shutil.copytree(ROOT / "projects" / "demo", proj, ignore=shutil.ignore_patterns("models", "tracks", "exports"))
    sys.path.insert(0, str(ROOT))
    from aamcore.project.project import Project

    p = Project.open(proj)
    out = {"annotated": len(p.annotated_frames("s1"))}
    built = None
    for key, algo, motion, ft in variants(algorithms, motions, features):
        if ft != built:
            cli("build", proj, "--subject", "s1", "--features", ft)
            built = ft
        cli("track", proj, "--subject", "s1", "--algorithm", algo, "--motion", motion)
        if key == algorithms[0]:
            out["evaluate_fit"] = cli("evaluate", proj, json_out=True)["subjects"]["s1"]["fit"]
        rows = []
        for c in p.clip_names("s1"):
            ref = p.reference_landmarks("s1", c)
            if ref is None or not np.isfinite(ref).any():
                continue
            r = per_frame(proj, "s1", c, ref)
            rows.append(r)
        n = np.array([r["frames"] for r in rows])
        lost = sum(r["lost_fraction"] * k for r, k in zip(rows, n, strict=False))
        agg = {"frames": int(n.sum()), "lost_fraction": float(lost / n.sum()),
               "over_006_not_lost": int(sum(r["over_006_not_lost"] for r in rows)),
               "fps_median_clip": float(np.median([r["fps"] for r in rows]))}
        e = np.concatenate([r.pop("errors") for r in rows])
        agg.update({"nme_mean": float(np.nanmean(e)), "nme_median": float(np.nanmedian(e)),
                    "nme_p95": float(np.nanpercentile(e, 95)), "nme_max": float(np.nanmax(e))})
        out[key] = agg
    return out


def transfer_project(proj: Path, source: tuple, target: tuple, algorithm="sic") -> float:
    """A new project at ``proj`` taken through the CLI up to a trained sparse mapping:
    ``source`` and ``target`` are ``(video, reference landmark JSON)``; every 10th frame of
    each is annotated from its JSON, then build, track, references, candidates, automatic
    pairs, train.  Returns the seconds from build to train."""
    shutil.rmtree(proj, ignore_errors=True)
    cli("init", proj, "--source", "src", source[0], "--target", "tgt", target[0], "--link")
    for subject, (video, lm) in (("src", source), ("tgt", target)):
        cli("import-landmarks", proj, "--subject", subject, "--clip", Path(video).stem, lm,
            "--frames", f"every:{STEP}")
    t0 = time.perf_counter()
    cli("build", proj)
    cli("track", proj, "--algorithm", algorithm)
    for subject in ("src", "tgt"):
        cli("reference", proj, "--subject", subject)
    cli("candidates", proj)
    cli("accept", proj, "--auto")
    cli("train", proj, "--method", "sparse")
    return time.perf_counter() - t0


def run_transfer(src: str, tgt: str, work: Path, algorithm="sic") -> dict:
    """Transfer with export, source clip ``src`` onto target clip ``tgt`` (the CLI path of
    :func:`transfer_project`, then ``transfer`` to an MP4); its frames/s as measured by
    ``transfer`` (decode, fit the source, map, synthesise, composite, encode)."""
    proj = work / f"transfer_{src}_{tgt}"
    prep = transfer_project(proj, (WILD / f"{src}.mp4", WILD / f"{src}.landmarks.json"),
                            (WILD / f"{tgt}.mp4", WILD / f"{tgt}.landmarks.json"), algorithm)
    out = proj / "exports" / f"{src}_on_{tgt}.mp4"
    out.parent.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    r = cli("transfer", proj, "--clip", src, "--method", "sparse", "--out", out, json_out=True)
    wall = time.perf_counter() - t0
    return {"source": src, "target": tgt, "frames": r.get("frames"), "transfer_fps": r.get("transfer_fps"),
            "transfer_wall_s": round(wall, 2), "prepare_s": round(prep, 1),
            "load_average": os.getloadavg()}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    _results.add_arguments(ap)
    ap.add_argument("--clips", default=",".join(WILD_CLIPS + ("grid_s1",)))
    ap.add_argument("--algorithms", default="sic,fast")
    ap.add_argument("--motions", default="flow",
                    help="track's start prediction(s), comma-separated (flow, velocity): side by side")
    ap.add_argument("--features", default="grey",
                    help="build's fitting features, comma-separated (grey, igo): side by side")
    ap.add_argument("--transfers", default="d3:d18,d3:s18",
                    help="SOURCE:TARGET wild clips transferred with export ('' for none)")
    ap.add_argument("--keep", metavar="DIR", help="keep the projects in DIR")
    args = ap.parse_args(argv)
    run = _results.Run("wild", argv)
    algorithms = args.algorithms.split(",")
    motions = args.motions.split(",")
    features = args.features.split(",")
    clips = [c for c in args.clips.split(",") if c]
    work = Path(args.keep) if args.keep else Path(tempfile.mkdtemp(prefix="wild_"))
    work.mkdir(parents=True, exist_ok=True)
    res = {"load_average_start": os.getloadavg(), "clips": {}}
    t0 = time.perf_counter()
    try:
        for c in clips:
            print(f"[wild] {c} ...", file=sys.stderr, flush=True)
            res["clips"][c] = (run_grid(work, algorithms, motions, features) if c == "grid_s1"
                              else run_wild(c, work, algorithms, motions, features))
            res["clips"][c]["load_average"] = os.getloadavg()
        res["transfers"] = {}
        for pair in filter(None, args.transfers.split(",")):
            a, b = pair.split(":")
            print(f"[wild] transfer {a} -> {b} ...", file=sys.stderr, flush=True)
            try:
                res["transfers"][pair] = run_transfer(a, b, work)
            except RuntimeError as e:  # record it, keep the tracking results
                res["transfers"][pair] = {"error": str(e)[-1500:]}
    finally:
        if not args.keep:
            shutil.rmtree(work, ignore_errors=True)
    res["load_average_end"] = os.getloadavg()
    res["seconds"] = round(time.perf_counter() - t0, 1)
    run.finish(res, save=args.save, print_json=args.json)
    if not args.json:
        head = ("clip", "variant", "mean", "p95", "max", "lost", ">.06ok", "fps")
        print(f"{head[0]:8s} {head[1]:14s} " + " ".join(f"{h:>7s}" for h in head[2:]))
        for c, r in res["clips"].items():
            for a, *_ in variants(algorithms, motions, features):
                x = r[a]
                print(f"{c:8s} {a:14s} {x.get('nme_mean', float('nan')):7.4f} {x.get('nme_p95', float('nan')):7.4f} "
                      f"{x.get('nme_max', float('nan')):7.4f} {x['lost_fraction']:6.3f} {x['over_006_not_lost']:6d} "
                      f"{x.get('fps', x.get('fps_median_clip')):7.1f}")
        for pair, t in res.get("transfers", {}).items():
            if "error" in t:
                print(f"transfer {pair}: FAILED {t['error'][-300:]}")
                continue
            load = t["load_average"][0]
            print(f"transfer {pair}: {t['frames']} frames, {t['transfer_fps']} frames/s (load {load:.1f})")
        print(f"load average {res['load_average_start']} -> {res['load_average_end']}, {res['seconds']} s")


if __name__ == "__main__":
    main()
