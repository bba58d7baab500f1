"""Evaluation (METHOD §7): every measure the project's state allows."""

from __future__ import annotations

import tempfile
from pathlib import Path
from typing import Any

import numpy as np

import aamcore.steps.plots
from aamcore.fitting.measures import nme
from aamcore.project.store import cached_model, load_mapping, load_pairs, load_track
from aamcore.steps.mappings import evaluate_mappings, pair_data, trained_methods
from aamcore.steps.models import _subjects
from aamcore.steps.transfer import dynamics, expression_coverage, lower_face_ratios, prepare_transfer, transfer_clip


def fit_measures(project, subject):
    """Tracking accuracy against the reference landmarks (METHOD §7), or None without any.

    Only frames with a reference that are not annotations count (they did not
    build the model).
    """
    errs, ids, fps, algos, n_frames = [], [], [], set(), 0
    for clip in project.clip_names(subject):
        ref = project.reference_landmarks(subject, clip)
        track = load_track(project, subject, clip)
        if track is None:
            continue
        keep = np.isfinite(ref).all(axis=(1, 2)) & ~track.annotated
        if keep.any():
            errs.append(nme(track.points[keep], ref[keep]))
            ids += [(clip, int(i)) for i in np.flatnonzero(keep)]
        fps.append((np.nan if track.fps is None else float(track.fps), len(ref)))
        n_frames += len(ref)
        algos.add(track.algorithm)
    if not ids:
        return None
    e = np.concatenate(errs)
    worst = int(np.argmax(e))
    total_fps = sum(n for _, n in fps) / sum(n / f for f, n in fps if f > 0) if fps else None
    return {
        "frames": len(e), "nme_mean": float(e.mean()), "nme_median": float(np.median(e)),
        "nme_p95": float(np.percentile(e, 95)), "nme_max": float(e.max()),
        "worst_frame": f"{ids[worst][0]}:{ids[worst][1]}", "fps": round(float(total_fps), 2) if total_fps else None,
        "algorithm": "+".join(sorted(algos)),
    }


def evaluate(project, progress=None, plots=None, transfer_speed=True) -> dict:
    """Every measure of METHOD §7 that the project's state allows (the ``evaluate --json`` object).

    Parameters
    ----------
    plots : path, optional
        Folder for PNG figures (mapping matrices, leave-one-out errors, dynamics).
    transfer_speed : bool
        Time a full transfer (fast fitter, synthesis, export) of the first unseen clip.

    Returns
    -------
    dict
        Every key of the CLI contract is present: ``mapping`` (no trained method or
        fewer than 3 pairs), ``dynamics`` (no unseen source clip) and ``transfer_fps``
        (not timed) are None when the project's state does not give them.
    """
    if plots:
        aamcore.steps.plots.require_matplotlib()  # before the measures, not after them
    # The contract's keys, None until measured ("prints at least" these: a reader should
    # not have to tell a missing measure from a failed one).
    out: dict[str, Any] = {"subjects": {}, "pairs": 0, "mapping": None, "dynamics": None, "transfer_fps": None}
    for subject in _subjects(project):
        entry: dict[str, Any] = {"annotated_frames": len(project.annotated_frames(subject))}
        aam = cached_model(project, subject)
        entry["modes"] = aam.n_modes if aam is not None else None
        entry["fit"] = fit_measures(project, subject)
        out["subjects"][subject] = entry
    pairs = load_pairs(project)
    out["pairs"] = len(pairs)
    out["distinct_target_frames"] = len({p.target for p in pairs})
    if project.annotated_frames(project.source) and project.annotated_frames(project.target):
        out["coverage"] = expression_coverage(project)
    methods = trained_methods(project)
    if not methods or len(pairs) < 3:
        return out
    data = pair_data(project, pairs, cached_model(project, project.source), cached_model(project, project.target))
    out["mapping"] = evaluate_mappings(project, methods, data=data)
    unseen = project.unseen_clips(project.source)
    plot_dir = Path(plots) if plots else None
    if plot_dir is not None:
        for m in methods:
            regs = load_mapping(project, m)
            aamcore.steps.plots.mapping_matrices({p: r.matrices()["W"] for p, r in regs.items() if "W" in r.matrices()},
                                  f"{m} mapping (source -> target parameters)", plot_dir / f"mapping_{m}.png")
        aamcore.steps.plots.loo_errors(out["mapping"], plot_dir / "loo_errors.png")
    if unseen:
        clip = unseen[0]
        default = project.settings.get("default_method", "sparse")
        default = default if default in methods else methods[-1]
        by = {}
        ratios = lower_face_ratios(project)  # once: the same two models for every method
        transfers = {m: prepare_transfer(project, m, data=data, ratios=ratios) for m in methods + ["mean"]}
        for m, transfer in transfers.items():
            d = dynamics(project, clip, m, transfer=transfer)
            by[m] = d["r"]
            if plot_dir is not None and m in (default, "mean"):
                aamcore.steps.plots.dynamics(d, f"{clip}: source and {m} result", plot_dir / f"dynamics_{m}.png")
        out["dynamics"] = {"clip": clip, "method": default, **by[default], "by_method": by,
                           "eye_opening": transfers[default].eye_opening}  # the setting they were made with
        if transfer_speed:
            # A timing, not a result anyone watches: the fast refit may lose frames the
            # stored track kept, and that must not refuse the whole evaluation.
            with tempfile.TemporaryDirectory() as tmp:
                r = transfer_clip(project, clip, Path(tmp) / "speed.mp4", method=default, refit=True, algorithm="fast",
                                  transfer=transfers[default], allow_lost=True)
            out["transfer_fps"] = r["transfer_fps"]
    return out
