"""Annotation effort with the model in the loop (issue 16): a simulated annotator.

The reference landmarks (dlib, every frame) are the truth.  Whenever the tool shows a
frame with predicted points, the annotator moves every point more than 1.5 px from the
truth onto it (each move counts) and accepts the frame, which becomes an annotation.

- **(a) from scratch**: every 5th frame of every clip is placed by hand (all 68 points
  count, today's demo: 90 frames x 68 = 6,120 points for s1), then build and track.
- **(b) the loop**: ``suggest_frames`` picks diverse frames; each is shown with
  ``predict_landmarks`` (the subject's AAM fit when it has one, else the nearest
  annotation carried by optical flow, else its mean face on a detection) and corrected;
  the model is rebuilt after every few; then, round after round, the clips are tracked
  and the frames ``review_frames`` ranks worst (lost, then by fit score: the tool never
  sees the truth) are shown with their predicted points and corrected, until tracking of
  all frames reaches mean NME <= 0.012 or the budget (the point moves of (a)) runs out.
  As in the editor, after each drag the tool re-places the points not touched yet from the
  dragged ones and the subject's shape model (``aamcore.annotation.complete``), so the
  annotator drags the farthest point, looks again, and stops when every point is within
  1.5 px (``--no-complete``: every far point is moved once, no completion).

Reported per data set: points moved, frames touched, resulting NME (all frames, and the
non-annotated ones), rounds, and the ratio (b)/(a) of point moves (goal: <= 0.10).

    python benchmarks/annotation_effort.py --json --save
    python benchmarks/annotation_effort.py --sets d3          # one data set, a table

Data sets: ``grid_s1`` (the demo's six s1 training clips, 450 frames, from the shared
GRID data), and the wild clips ``s18`` and ``d19`` (``../shared/data/wild``).  Runs in one
process through ``aamcore.steps`` on temporary projects (clips linked, not copied).
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _results
from _data import ROOT, S1_TRAIN_CLIPS, SHARED_DATA, clip_path, landmarks, require_shared_data

sys.path.insert(0, str(ROOT))

#: The annotator moves a point when it is farther than this from the truth (pixels).
MOVE_PX = 1.5
TARGET_NME = 0.012
SCRATCH_STEP = 5
SETS = ("grid_s1", "s18", "d19")


def dataset(name: str):
    """(clip paths, truth per clip stem)."""
    if name == "grid_s1":
        return ([clip_path("s1", c) for c in S1_TRAIN_CLIPS],
                {c: np.asarray(landmarks("s1", c)) for c in S1_TRAIN_CLIPS})
    path = SHARED_DATA / "wild" / f"{name}.mp4"
    with open(SHARED_DATA / "wild" / f"{name}.landmarks.json", encoding="utf-8") as f:
        truth = np.asarray(json.load(f)["points"], dtype=np.float64)
    return [path], {name: truth}


class Annotator:
    """Counts the work: moves every point more than ``MOVE_PX`` off onto the truth."""

    def __init__(self, project, subject, truth):
        self.project, self.subject, self.truth = project, subject, truth
        self.moves = 0
        self.frames = 0
        self.log: list = []

    def place(self, clip, index, predicted=None, how="scratch", model=None, complete=False):
        from aamcore.annotation.complete import simulate_corrections

        t = self.truth[clip][index]
        if predicted is None:  # from scratch: every point is placed
            pts, moved = t.copy(), 68
        else:
            # with completion the tool re-places the untouched points after every drag
            # (the GUI's "the rest follows"); without, every far point is moved once
            pts, moved = simulate_corrections(predicted, t, model, tol=MOVE_PX, complete=complete)
        self.project.set_annotation(self.subject, clip, index, pts)
        self.moves += moved
        self.frames += 1
        self.log.append((clip, int(index), how, moved))
        return moved


def tracking_nme(project, subject, truth, tracks) -> dict:
    from aamcore.fitting.measures import nme

    every, free = [], []
    lost = 0
    for clip, t in tracks.items():
        e = nme(t.points, truth[clip])
        every.append(e)
        free.append(e[~t.annotated])
        lost += int((t.lost & ~t.annotated).sum())
    every, free = np.concatenate(every), np.concatenate(free)
    return {"nme_all": float(np.nanmean(every)), "nme_not_annotated": float(np.nanmean(free)),
            "nme_p95_all": float(np.nanpercentile(every, 95)), "lost_frames": lost}


def new_project(work: Path, paths) -> object:
    from aamcore.project.project import Project

    # The target subject is never built: any clip will do.
    return Project.create(work, source=("src", list(paths)), target=("tgt", [paths[0]]), link=True)


def strategy_a(work: Path, paths, truth) -> dict:
    from aamcore.steps.landmarks import track_subject
    from aamcore.steps.models import build_subject

    p = new_project(work / "a", paths)
    ann = Annotator(p, "src", truth)
    for clip in p.clip_names("src"):
        for i in range(0, p.clip("src", clip).n_frames, SCRATCH_STEP):
            ann.place(clip, i)
    build_subject(p, "src")
    tracks = track_subject(p, "src")
    return {"points_moved": ann.moves, "frames_touched": ann.frames, **tracking_nme(p, "src", truth, tracks)}


def strategy_b(work: Path, paths, truth, budget: int, first: int, per_round: int, rebuild_every: int,
               max_rounds: int, seed: int = 0, complete: bool = True, mix: bool = True) -> dict:
    from aamcore.io.video.reader import VideoReader
    from aamcore.steps.landmarks import (
        completion_shape_model,
        predict_landmarks,
        review_frames,
        suggest_frames,
        track_subject,
    )
    from aamcore.steps.models import build_subject

    p = new_project(work / "b", paths)
    ann = Annotator(p, "src", truth)
    readers = {c: VideoReader(p.clip_path("src", c)) for c in p.clip_names("src")}
    kinds: dict = {}
    built = False

    def show(clip, i, how):
        s = predict_landmarks(p, "src", clip, i, reader=readers[clip])
        kinds[s.kind] = kinds.get(s.kind, 0) + 1
        model = completion_shape_model(p, "src") if complete else None
        return ann.place(clip, i, s.points, f"{how}/{s.kind}", model=model, complete=complete)

    t0 = time.perf_counter()
    # With ``mix`` each review round also takes the next of a second list of suggestions,
    # made once the first ones are annotated (so it complements them): the user alternating
    # "Next suggested frame" and "Next frame to check"
    picks = suggest_frames(p, "src", first, seed=seed)
    since = 0
    for r in picks:
        show(r["clip"], r["frame"], "suggested")
        since += 1
        n_ann = len(p.annotated_frames("src"))
        if n_ann >= 5 and (not built or since >= rebuild_every):
            build_subject(p, "src")
            built, since = True, 0
    if not built or since:
        build_subject(p, "src")
    more = suggest_frames(p, "src", max(1, max_rounds * per_round // 2), seed=seed) if mix else []
    rounds = []
    tracks = track_subject(p, "src")
    result = tracking_nme(p, "src", truth, tracks)
    rounds.append({"moves": ann.moves, "frames": ann.frames, **result})
    while result["nme_all"] > TARGET_NME and len(rounds) <= max_rounds:
        todo = []
        n_worst = per_round - (per_round // 2 if mix else 0)
        while mix and more and len(todo) < per_round - n_worst:
            r = more.pop(0)
            if not p.annotation_path("src", r["clip"], r["frame"]).exists():
                todo.append((r["clip"], r["frame"], "suggested"))
        for r in review_frames(p, "src"):
            # keep the round's frames apart: neighbours of a bad frame share its problem,
            # and one of them annotated re-seeds the others
            if all(r["clip"] != c or abs(r["frame"] - i) > 4 for c, i, _ in todo):
                todo.append((r["clip"], r["frame"], "review"))
            if len(todo) == per_round:
                break
        if not todo:
            break
        for clip, i, how in todo:
            if ann.moves >= budget:
                break
            show(clip, i, how)
        if ann.moves >= budget:
            break
        build_subject(p, "src")
        tracks = track_subject(p, "src")
        result = tracking_nme(p, "src", truth, tracks)
        rounds.append({"moves": ann.moves, "frames": ann.frames, **result})
    for r in readers.values():
        r.close()
    return {"points_moved": ann.moves, "frames_touched": ann.frames, **result,
            "reached_target": bool(result["nme_all"] <= TARGET_NME), "rounds": rounds,
            "predictions": kinds, "frames": [list(x) for x in ann.log],
            "wall_s": round(time.perf_counter() - t0, 1)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sets", default=",".join(SETS), help="comma-separated: grid_s1, d0, d3, ...")
    ap.add_argument("--first", type=int, default=8, help="suggested frames annotated before the first track")
    ap.add_argument("--per-round", type=int, default=2,
                    help="frames corrected per review round (half the worst, half the next suggested)")
    ap.add_argument("--rebuild-every", type=int, default=3, help="rebuild after this many new annotations")
    ap.add_argument("--max-rounds", type=int, default=25)
    ap.add_argument("--skip-a", action="store_true", help="(a) counted, not built and tracked")
    ap.add_argument("--no-mix", action="store_true",
                    help="review rounds take the worst frames only (default: half worst, half the next suggested)")
    ap.add_argument("--no-complete", action="store_true",
                    help="the annotator moves every far point once (no completion of the rest after a drag)")
    _results.add_arguments(ap)
    args = ap.parse_args(argv)
    require_shared_data()
    run = _results.Run("annotation_effort")
    out: dict = {"settings": {"move_px": MOVE_PX, "target_nme": TARGET_NME, "scratch_step": SCRATCH_STEP,
                              "first": args.first, "per_round": args.per_round,
                              "rebuild_every": args.rebuild_every, "max_rounds": args.max_rounds,
                              "fit_algorithm": "sic", "motion": "flow", "completion": not args.no_complete,
                              "mix": not args.no_mix},
                 "sets": {}}
    for name in args.sets.split(","):
        paths, truth = dataset(name)
        work = Path(tempfile.mkdtemp(prefix=f"annotation_effort_{name}_"))
        try:
            if args.skip_a:
                frames = sum(len(range(0, len(t), SCRATCH_STEP)) for t in truth.values())
                a = {"points_moved": 68 * frames, "frames_touched": frames}
            else:
                a = strategy_a(work, paths, truth)
            b = strategy_b(work, paths, truth, budget=a["points_moved"], first=args.first,
                           per_round=args.per_round, rebuild_every=args.rebuild_every,
                           max_rounds=args.max_rounds, complete=not args.no_complete, mix=not args.no_mix)
        finally:
            shutil.rmtree(work, ignore_errors=True)
        ratio = b["points_moved"] / a["points_moved"]
        out["sets"][name] = {"frames": int(sum(len(t) for t in truth.values())), "a": a, "b": b,
                             "ratio_b_to_a": round(ratio, 4),
                             "goal_met": bool(b["reached_target"] and ratio <= 0.10)}
        print(f"{name}: (a) {a['points_moved']} moves, {a['frames_touched']} frames, "
              f"NME {a.get('nme_all', float('nan')):.4f} | (b) {b['points_moved']} moves, "
              f"{b['frames_touched']} frames, NME {b['nme_all']:.4f} ({len(b['rounds'])} tracks) | "
              f"ratio {ratio:.3f}", file=sys.stderr)
    out["goal_met_all"] = all(v["goal_met"] for v in out["sets"].values())
    run.finish(out, save=args.save, print_json=args.json)
    return 0


if __name__ == "__main__":
    sys.exit(main())
