"""The commands of the ``aamcore`` command line: the only code of aamcore that prints.

Each ``cli_<command>(args)`` opens the project, calls the step of
:mod:`aamcore.steps`, reports on stderr and returns the JSON-able result
(``--json`` prints it on stdout: see :mod:`aamcore.cli.main`).
"""

from __future__ import annotations

import sys
import time

import numpy as np

from aamcore.cli.batch import cli_track_many
from aamcore.cli.progress import ProgressBar
from aamcore.io.landmarks.plausibility import MAX_OUTSIDE_POINTS
from aamcore.project.project import Project, format_frame_id, parse_frame_id
from aamcore.project.store import load_pairs, save_pairs
from aamcore.steps.correspondence import (
    auto_accept,
    candidates,
    compute_ssim,
    expression_data,
    pair_warnings,
    parse_pair,
    suggest_reference,
)
from aamcore.steps.evaluate import evaluate
from aamcore.steps.landmarks import export_landmarks, import_landmarks, suggest_frames, track_subject
from aamcore.steps.mappings import MAPPING_METHODS, stale_mapping_warning, train
from aamcore.steps.models import _subjects, build_subject
from aamcore.steps.run import run
from aamcore.steps.transfer import (
    dynamics,
    expression_coverage,
    outline_warnings,
    prepare_transfer,
    scene_landmarks,
    tracked_landmarks,
    transfer_clip,
)


def cli_init(args):
    proj = Project.create(
        args.project,
        source=(args.source[0], args.source[1:]),
        target=(args.target[0], args.target[1:]),
        link=args.link,
        progress=ProgressBar("probing clips"),
    )
    n = sum(len(s.clips) for s in proj.subjects.values())
    print(f"created project {proj.root} with {n} clips", file=sys.stderr)
    return {"project": str(proj.root), "subjects": {k: sorted(v.clips) for k, v in proj.subjects.items()}}


def cli_add_clip(args):
    proj = Project.open(args.project)
    names = proj.add_clips(args.subject, args.clips, link=args.link, progress=ProgressBar("probing clips"))
    return {"subject": args.subject, "added": names}


def cli_import_landmarks(args):
    proj = Project.open(args.project)
    done = import_landmarks(
        proj,
        args.subject,
        args.clip,
        args.file,
        frames=args.frames,
        reference=args.reference,
        check_checksum=not args.ignore_checksum,
        progress=ProgressBar("importing landmarks"),
    )
    kind = "reference landmarks" if args.reference else "annotations"
    print(f"imported {len(done.frames)} frames of {kind} into {args.subject}/{args.clip}", file=sys.stderr)
    if done.skipped:
        print(f"left out {len(done.skipped)} frames where the face leaves the image (more than "
              f"{MAX_OUTSIDE_POINTS} of 68 points outside it): {', '.join(map(str, done.skipped))}", file=sys.stderr)
    return {"subject": args.subject, "clip": args.clip, "frames": done.frames, "skipped": done.skipped,
            "reference": args.reference}


def cli_export_landmarks(args):
    proj = Project.open(args.project)
    proj.check_output_path(args.out, "export")
    counts = export_landmarks(proj, args.subject, args.format, args.out, overwrite=args.overwrite,
                              worst=getattr(args, "worst", None))
    print(
        f"exported {counts['annotation']} annotated and {counts['tracked']} tracked frames to {args.out}",
        file=sys.stderr,
    )
    for r in counts.get("worst", []):
        flag = "lost" if r["lost"] else f"score {r['score']:.2f}"
        print(f"  {r['clip']}:{r['frame']}  {flag}", file=sys.stderr)
    return {"out": str(args.out), **counts}


def cli_suggest_frames(args):
    proj = Project.open(args.project)
    picks = suggest_frames(proj, args.subject, args.n, method=args.method, seed=args.seed,
                           progress=ProgressBar("suggest-frames"))
    if not args.json:
        for r in picks:
            print(f"{r['clip']}:{r['frame']}")
    return {"subject": args.subject, "method": args.method, "seed": args.seed, "frames": picks}


def cli_build(args):
    project = Project.open(args.project)
    out = {}
    for subject in _subjects(project, args.subject):
        t0 = time.perf_counter()
        aam = build_subject(project, subject, ProgressBar(f"building {subject}: decoding frames"),
                            features=getattr(args, "features", None))
        dt = time.perf_counter() - t0
        print(f"built {subject}: modes {aam.n_modes} in {dt:.1f} s", file=sys.stderr)
        out[subject] = {"annotated_frames": aam.n_train, "modes": aam.n_modes, "seconds": round(dt, 2)}
    return {"subjects": out}


def cli_track(args):
    project = Project.open(args.project)
    if args.workers or args.scheduler:  # one job per clip on Dask
        return cli_track_many(project, args)
    out = {}
    for subject in _subjects(project, args.subject):
        clips = [args.clip] if args.clip else None
        if args.clip:
            project.clip(subject, args.clip)
        tracks = track_subject(project, subject, clips, args.algorithm, ProgressBar(f"tracking {subject}"),
                               motion=getattr(args, "motion", None))
        lost = int(sum(t.lost.sum() for t in tracks.values()))
        frames = int(sum(t.n_frames for t in tracks.values()))
        print(f"tracked {subject}: {frames} frames in {len(tracks)} clip{'' if len(tracks) == 1 else 's'}, {lost} lost",
              file=sys.stderr)
        out[subject] = {"clips": len(tracks), "frames": frames, "lost": lost}
    return {"subjects": out}


def cli_reference(args):
    project = Project.open(args.project)
    if args.frame:
        fid = parse_frame_id(args.frame)
        project.clip(args.subject, fid[0])
        how = "set"
    else:
        fid = suggest_reference(project, args.subject)
        how = "suggested"
    project.set_reference_frame(args.subject, fid)
    data = expression_data(project, args.subject)
    d = data.distances[data.row(fid)] if fid in data.frame_ids else None
    print(f"{args.subject}: reference frame {format_frame_id(fid)} ({how})", file=sys.stderr)
    return {"subject": args.subject, "frame": format_frame_id(fid), "how": how,
            "distances": None if d is None else [float(v) for v in d]}


def _quantiles(x) -> dict:
    x = np.asarray(x, dtype=float)
    x = x[np.isfinite(x)]
    if x.size == 0:
        return {}
    q = np.percentile(x, [5, 25, 50, 75, 95])
    return {"min": float(x.min()), "p5": q[0], "p25": q[1], "median": q[2], "p75": q[3], "p95": q[4],
            "max": float(x.max())}


def cli_candidates(args):
    project = Project.open(args.project)
    c = candidates(project, args.delta, args.top, ProgressBar("SSIM of expression images"))
    S = compute_ssim(project).matrix
    best = np.sort(np.where(np.isnan(S), -np.inf, S), axis=1)[:, ::-1]
    k = min(args.top, S.shape[1])
    print(
        f"{len(c.source_ids)} source x {len(c.target_ids)} target frames; delta {c.delta:.4f}; "
        f"median {np.median(c.counts):.0f} candidates per source frame",
        file=sys.stderr,
    )
    rows = []
    for i, fid in enumerate(c.source_ids):
        ok = c.indices[i] >= 0
        rows.append({
            "source": format_frame_id(fid),
            "count": int(c.counts[i]),
            "candidates": [{"target": format_frame_id(c.target_ids[j]), "ssim": float(s)}
                           for j, s in zip(c.indices[i][ok], c.scores[i][ok], strict=True)],
        })
    return {
        "delta": c.delta, "top": c.top_k, "source_frames": len(c.source_ids), "target_frames": len(c.target_ids),
        "median_count": float(np.median(c.counts)),
        "ssim": {"all": _quantiles(S), "best": _quantiles(best[:, 0]), "kth_best": _quantiles(best[:, k - 1])},
        "frames": rows,
    }


def cli_accept(args):
    project = Project.open(args.project)
    if args.auto:
        pairs = auto_accept(project, max_pairs=args.max)
        n_auto = sum(p.how == "auto" for p in pairs)
        print(f"accepted {n_auto} automatic pairs ({len(pairs)} in all)", file=sys.stderr)
    else:
        parsed = [parse_pair(t) for t in args.pair]
        for s, t in parsed:  # frames of the clips first: a typo is said before any work
            project.check_frame(project.source, *s)
            project.check_frame(project.target, *t)
        source = expression_data(project, project.source)
        target = expression_data(project, project.target)
        ssim = compute_ssim(project, source=source, target=target)
        pairs = load_pairs(project)
        for s, t in parsed:  # check everything before changing anything
            source.row(s), target.row(t)
        for s, t in parsed:
            pairs.accept(s, t, ssim=float(ssim.matrix[source.row(s), target.row(t)]), how="manual")
        save_pairs(project, pairs)
        print(f"accepted {len(parsed)} pairs ({len(pairs)} in all)", file=sys.stderr)
    targets = {p.target for p in pairs}
    warnings = pair_warnings(project, pairs)
    for w in warnings:
        print(f"warning: {w}", file=sys.stderr)
    return {"pairs": len(pairs), "distinct_target_frames": len(targets),
            "auto": sum(p.how == "auto" for p in pairs), "manual": sum(p.how == "manual" for p in pairs),
            "warnings": warnings}


def cli_train(args):
    project = Project.open(args.project)
    methods = list(MAPPING_METHODS) if args.method == "all" else [args.method]
    t0 = time.perf_counter()
    regs = train(project, methods, ProgressBar("training mappings"))
    print(f"trained {', '.join(regs)} on {len(load_pairs(project))} pairs in {time.perf_counter() - t0:.1f} s",
          file=sys.stderr)
    return {"methods": list(regs), "pairs": len(load_pairs(project)),
            "modes": {m: {p: [int(r.n_out), int(r.n_in)] for p, r in parts.items()} for m, parts in regs.items()}}


def cli_transfer(args):
    project = Project.open(args.project)
    method = args.method or project.settings.get("default_method", "sparse")
    project.clip(project.source, args.clip)
    project.check_output_path(args.out, "transfer output")
    # The clip's and the scene's landmarks are read once, for the checks and the transfer
    # (read three and two times before: ~50 ms of a 1.7 s command).
    source = tracked_landmarks(project, project.source, args.clip)
    scene = scene_landmarks(project, args.onto)
    # Said before the (long) transfer, so the user can stop it and add footage first.
    warnings = expression_coverage(project, args.clip, source_points=source[1])["warnings"]
    stale = stale_mapping_warning(project, method)
    warnings += [stale] if stale else []
    # The outline check needs the prepared maps; the transfer reuses them (shapes only: ~20 ms).
    transfer = prepare_transfer(project, method, eye_opening=args.eye_opening)
    d = dynamics(project, args.clip, method, args.onto, transfer, source=source, scene=scene)
    warnings += outline_warnings(project, d, args.onto)
    for w in warnings:
        print(f"warning: {w}", file=sys.stderr)
    r = transfer_clip(project, args.clip, args.out, args.onto, method, args.layout, args.landmarks,
                      ProgressBar(f"transferring {args.clip}"), transfer=transfer, allow_lost=args.allow_lost,
                      overwrite=args.overwrite, source=source, scene=scene)
    lost = f"; {r['lost']} source and {r['scene_lost']} scene frames lost" if r["lost"] or r["scene_lost"] else ""
    print(f"wrote {r['path']} ({r['frames']} frames at {r['fps']:g} fps, {r['transfer_fps']} frames/s{lost})",
          file=sys.stderr)
    r["eye_opening"] = transfer.eye_opening
    r["warnings"] = warnings
    return r


def cli_evaluate(args):
    project = Project.open(args.project)
    return evaluate(project, plots=args.plots)


def cli_run(args):
    project = Project.open(args.project)
    r = run(project, ProgressBar, lambda m: print(m, file=sys.stderr))
    for v in r["videos"]:
        print(f"video: {v}", file=sys.stderr)
    return r


def cli_invalidate(args):
    project = Project.open(args.project)
    if project.check_clip(args.subject, args.clip):  # nothing to accept: remove nothing
        print(f"{args.subject}/{args.clip}: the video is unchanged; nothing removed", file=sys.stderr)
        return {"subject": args.subject, "clip": args.clip, "changed": False, "removed": []}
    removed = project.invalidate_clip(args.subject, args.clip)
    rel = [p.relative_to(project.root).as_posix() for p in removed]
    print(f"{args.subject}/{args.clip}: new video accepted; removed {len(rel)} files made from the old one"
          + (f": {', '.join(rel)}" if rel else ""), file=sys.stderr)
    return {"subject": args.subject, "clip": args.clip, "changed": True, "removed": rel}
