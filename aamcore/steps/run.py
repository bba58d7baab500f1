"""Every step with defaults, end to end (``aamcore run``)."""

from __future__ import annotations

import time

from aamcore.steps.correspondence import auto_accept, candidates, pair_warnings, suggest_reference
from aamcore.steps.landmarks import track_subject
from aamcore.steps.mappings import MAPPING_METHODS, train
from aamcore.steps.models import _subjects, build_subject
from aamcore.steps.transfer import (
    dynamics,
    expression_coverage,
    outline_warnings,
    prepare_transfer,
    scene_landmarks,
    tracked_landmarks,
    transfer_clip,
)


def run(project, progress_factory=None, log=None) -> dict:
    """Every step with defaults: build, track, references, candidates, automatic pairs,
    train all methods, transfer every unseen source clip into ``exports/``.

    Parameters
    ----------
    progress_factory : callable, optional
        ``progress_factory(label) -> progress`` for each long step.
    log : callable, optional
        ``log(message)`` after each step.
    """
    bar = progress_factory or (lambda label: None)
    say = log or (lambda message: None)
    t_all = time.perf_counter()
    steps = {}

    def step(name, fn):
        t0 = time.perf_counter()
        result = fn()
        steps[name] = round(time.perf_counter() - t0, 2)
        say(f"{name}: done in {steps[name]:.1f} s")
        return result

    for subject in _subjects(project):
        step(f"build {subject}", lambda s=subject: build_subject(project, s, bar(f"building {s}")))
    for subject in _subjects(project):
        step(f"track {subject}", lambda s=subject: track_subject(project, s, progress=bar(f"tracking {s}")))
    for subject in _subjects(project):
        if project.reference_frame(subject) is None:
            project.set_reference_frame(subject, suggest_reference(project, subject))
    step("candidates", lambda: candidates(project, project.settings.get("delta"), project.settings.get("top_k", 5),
                                          bar("SSIM of expression images")))
    pairs = step("accept --auto", lambda: auto_accept(project, project.settings.get("auto_pairs", 100)))
    step("train", lambda: train(project, MAPPING_METHODS, bar("training mappings")))
    method = project.settings.get("default_method", "sparse")
    warnings: list = []

    def warn(w):
        warnings.append(w)
        say(f"warning: {w}")

    for w in expression_coverage(project)["warnings"] + pair_warnings(project, pairs):
        warn(w)
    videos = []
    unseen = project.unseen_clips(project.source)
    if not unseen:
        # Every source clip trained the models: a transfer of one is no test of the maps, so
        # run makes none, and says how to get one rather than finishing silently.
        first = project.clip_names(project.source)[0]
        w = (f"no unseen source clip, so nothing was transferred: every clip of {project.source!r} is "
             f"annotated. Add one (aamcore add-clip {project.root} --subject {project.source} CLIP) or "
             f"transfer a training clip (aamcore transfer {project.root} --clip {first} --out FILE.mp4)")
        warn(w)
    transfer = prepare_transfer(project, method) if unseen else None
    scene = scene_landmarks(project, None) if unseen else None  # one scene for every clip: read once
    for clip in unseen:
        source = tracked_landmarks(project, project.source, clip)
        for w in outline_warnings(project, dynamics(project, clip, method, transfer=transfer, source=source,
                                                    scene=scene)):
            warn(w)
        # The dubbed target video, and source | result beside it for judging the transfer.
        for layout, suffix in (("target", ""), ("side-by-side", "_side-by-side")):
            out = project.exports_dir / f"{clip}_{method}{suffix}.mp4"
            r = step(f"transfer {clip} ({layout})", lambda c=clip, o=out, lay=layout, t=transfer, s=source:
                     transfer_clip(project, c, o, method=method, layout=lay, progress=bar(f"transferring {c}"),
                                   transfer=t, source=s, scene=scene))
            videos.append(r["path"])
        if r["lost"] or r["scene_lost"]:  # once a clip (both layouts hold the same frames)
            n = project.clip(project.source, clip).n_frames
            warn(f"{project.source}/{clip}: {r['lost']} of {n} source frames and {r['scene_lost']} scene frames "
                 "lost by the tracker; the video holds the last well-tracked face there (the target's mean "
                 "face before the first). Annotate a few of those frames, then build and track again")
    return {"pairs": len(pairs), "videos": videos, "seconds": round(time.perf_counter() - t_all, 1), "steps": steps,
            "warnings": warnings}
