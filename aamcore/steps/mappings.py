"""Mappings (METHOD §5, §7): the parameters of the accepted pairs, training the
regressors W_u, W_l, W_t of each method, and their leave-one-out evaluation."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from aamcore.errors import ModelError, ProjectError
from aamcore.io.video.reader import VideoReader
from aamcore.mapping.base import PARTS, frame_groups, make_regressor, resolve_method
from aamcore.mapping.evaluation import leave_one_out
from aamcore.mapping.linear import RidgeRegressor, SparseRegressor
from aamcore.mapping.theobald import TheobaldRegressor, shape_prior_options, theobald_shape_map, theobald_texture_map
from aamcore.progress import report
from aamcore.project.store import load_model, load_pairs, mapping_inputs, mapping_stale, save_mapping
from aamcore.steps.landmarks import frame_landmarks
from aamcore.threads import one_blas_thread

#: Mapping methods trained by default (METHOD §5), in display order.
MAPPING_METHODS = ("theobald", "ridge", "sparse", "gp")


def frame_params(project, subject, frame_ids, aam=None, progress=None) -> dict:
    """u, l, t (and similarities) of frames, from their landmarks and images.

    Returns
    -------
    dict of str to ndarray
        ``u`` (N, a), ``l`` (N, b), ``t`` (N, c), ``sim_upper`` / ``sim_lower`` /
        ``sim_full`` (N, 4), ``points`` (N, 68, 2).
    """
    aam = aam or load_model(project, subject)
    by_clip: dict[str, list] = {}
    for k, (clip, i) in enumerate(frame_ids):
        by_clip.setdefault(clip, []).append((k, i))
    rows = [None] * len(frame_ids)
    pts_all = np.zeros((len(frame_ids), 68, 2))
    done = 0
    for clip, items in by_clip.items():
        pts, kind = frame_landmarks(project, subject, clip)
        with VideoReader(project.clip_path(subject, clip)) as reader:
            for k, i in sorted(items, key=lambda e: e[1]):
                if kind[i] == "":
                    raise ProjectError(f"{subject}/{clip}: frame {i} has no landmarks "
                                       "(annotate it or run 'aamcore track')")
                rows[k] = aam.project_frame(reader[i], pts[i])
                pts_all[k] = pts[i]
                done += 1
                report(progress, done, len(frame_ids))
    out = {f: np.stack([getattr(r, f) for r in rows]) for f in ("u", "l", "t", "sim_full", "sim_upper", "sim_lower")}
    out["points"] = pts_all
    return out


@dataclass
class PairData:
    """The parameters of both frames of every accepted pair."""

    source_ids: list
    target_ids: list
    source: dict  # frame_params of the source frames
    target: dict  # frame_params of the target frames

    def X(self, part):
        return self.source[PARTS[part]]

    def Y(self, part):
        return self.target[PARTS[part]]


def pair_data(project, pairs=None, source_aam=None, target_aam=None, progress=None) -> PairData:
    """Parameters of the accepted pairs (ModelError when there are too few)."""
    pairs = list(pairs if pairs is not None else load_pairs(project))
    if len(pairs) < 3:
        raise ModelError(
            f"{project.root}: {len(pairs)} accepted pairs; at least 3 are needed to learn a mapping "
            "(accept pairs, or run 'aamcore accept --auto')"
        )
    sids = [p.source for p in pairs]
    tids = [p.target for p in pairs]
    src = frame_params(project, project.source, sids, source_aam)
    tgt = frame_params(project, project.target, tids, target_aam)
    return PairData(sids, tids, src, tgt)


def theobald_maps(source_aam, target_aam) -> dict:
    """Theobald et al.'s W for upper, lower and texture (no pairs needed)."""
    src_ref, tgt_ref = source_aam.reference, target_aam.reference
    n_ch = source_aam.texture.n_channels

    def warp(mode):
        # Source reference texture -> target reference frame: sample the (extended)
        # source reference image where each target mask pixel falls under the
        # source reference shape (same markup, target triangulation).
        img = src_ref.extend(src_ref.texture_to_image(np.asarray(mode).reshape(-1, n_ch)))
        return tgt_ref.warp_to_reference(img, src_ref.shape).ravel()

    return {
        "upper": theobald_shape_map(source_aam.upper.mean, source_aam.upper.components,
                                    target_aam.upper.mean, target_aam.upper.components),
        "lower": theobald_shape_map(source_aam.lower.mean, source_aam.lower.components,
                                    target_aam.lower.mean, target_aam.lower.components),
        "texture": theobald_texture_map(source_aam.texture.components, target_aam.texture.components, warp),
    }


def fit_mapping(method, data: PairData, theobald=None) -> dict:
    """The three regressors ``{"upper", "lower", "texture"}`` of one method fitted on the
    pairs (``theobald``: the W of :func:`theobald_maps`, for that method).

    Cross-validation folds are grouped by target frame, with codes that are the same
    in every process (a hash of the id is salted per process).
    """
    groups = frame_groups(data.target_ids, "target frames")
    regs = {}
    for part in PARTS:
        m = resolve_method(method, part)
        if m == "theobald":
            assert theobald is not None, "the theobald method needs theobald_maps"
            regs[part] = TheobaldRegressor(W=theobald[part]).fit()
        else:
            opts = shape_prior_options(m, part, theobald)
            regs[part] = make_regressor(m, **opts).fit(data.X(part), data.Y(part), groups=groups)
    return regs


@one_blas_thread
def train(project, methods=None, progress=None, data=None, inputs=None) -> dict:
    """Learn W_u, W_l, W_t for each method from the accepted pairs, and save them.

    ``inputs``: :func:`aamcore.project.store.mapping_inputs` as they were when ``data`` was
    read (taken here, before anything is read, when None): each mapping records what it was
    trained on, so a pair changed during the training leaves it stale, not fresh.

    Returns
    -------
    dict
        ``{method: {"upper": Regressor, "lower": ..., "texture": ...}}``.
    """
    methods = list(methods or MAPPING_METHODS)
    inputs = mapping_inputs(project) if inputs is None else inputs
    src, tgt = load_model(project, project.source), load_model(project, project.target)
    data = data or pair_data(project, source_aam=src, target_aam=tgt)
    # Theobald's shape maps are also the learnt linear methods' prior (mapping.shape_prior_options).
    theo = theobald_maps(src, tgt)
    out = {}
    for k, method in enumerate(methods):
        regs = fit_mapping(method, data, theo)
        save_mapping(project, method, regs, inputs=inputs)
        out[method] = regs
        report(progress, k + 1, len(methods))
    return out


def _reconstructors(target_aam):
    """Target-model reconstructions used by the mapping measures (METHOD §7)."""
    up, lo, tex = target_aam.upper, target_aam.lower, target_aam.texture

    def shapes(u, l):  # noqa: E741 - the paper's name
        # All 37 + 34 = 71 points, in the model's mean frame (image pixels at mean scale).
        a = up.mean[None] + (u @ up.components).reshape(len(u), -1, 2)
        b = lo.mean[None] + (l @ lo.components).reshape(len(l), -1, 2)
        return np.concatenate([a, b], axis=1)

    def textures(t):
        return tex.mean[None] + t @ tex.components

    return shapes, textures


@one_blas_thread
def evaluate_mappings(project, methods=None, progress=None, data=None) -> dict:
    """Leave-one-out RMSE of reconstructed shape and texture per method and the mean predictor.

    Held-out pairs take with them every pair sharing their target frame or
    with a source frame within 2 frames (METHOD §7).
    """
    methods = [m for m in (methods or MAPPING_METHODS) if m != "mean"] + ["mean"]
    src, tgt = load_model(project, project.source), load_model(project, project.target)
    data = data or pair_data(project, source_aam=src, target_aam=tgt)
    shapes, textures = _reconstructors(tgt)
    theo = theobald_maps(src, tgt)  # also the learnt linear shape maps' prior
    out = {}
    for k, method in enumerate(methods):
        pred = {}
        for part in PARTS:
            if method == "theobald":  # no training: the same W for every held-out pair
                assert theo is not None
                pred[part] = TheobaldRegressor(W=theo[part]).fit().predict(data.X(part))
            else:
                m = resolve_method(method, part)
                options: dict[str, Any] = shape_prior_options(m, part, theo)
                if m in ("ridge", "sparse"):
                    # Lambda is chosen once, by cross-validation over all pairs grouped by
                    # target frame, then held fixed while each pair is left out (as gp's
                    # hyperparameters are): a nested search per held-out pair would cost
                    # 100 cross-validations for a lambda that barely moves.
                    groups = frame_groups(data.target_ids, "target frames")
                    fitted = make_regressor(m, **options).fit(data.X(part), data.Y(part), groups=groups)
                    assert isinstance(fitted, (RidgeRegressor, SparseRegressor))
                    options["lam"] = fitted.lambda_
                pred[part] = leave_one_out(m, data.X(part), data.Y(part),
                                           data.source_ids, data.target_ids, **options).predictions
        ds = shapes(pred["upper"], pred["lower"]) - shapes(data.Y("upper"), data.Y("lower"))
        dt = textures(pred["texture"]) - textures(data.Y("texture"))
        out[method] = {
            "shape_rmse": float(np.sqrt((ds ** 2).sum(-1).mean())),
            "texture_rmse": float(np.sqrt((dt ** 2).mean())),
        }
        report(progress, k + 1, len(methods))
    return out


def stale_mapping_text(method: str) -> str:
    """What to say of ``method``'s mapping once it is known to be stale."""
    return (f"the {method} mapping was trained before the accepted pairs or a model last changed, "
            "so it maps as they were: run 'aamcore train' again")


def stale_mapping_warning(project, method: str) -> str | None:
    """:func:`stale_mapping_text` when ``method``'s mapping was trained on other pairs or
    models than the project's now (:func:`aamcore.project.store.mapping_stale`), else None."""
    return stale_mapping_text(method) if mapping_stale(project, method) else None


def trained_methods(project) -> list:
    """Mapping methods with a trained file, in display order."""
    return [m for m in MAPPING_METHODS if project.mapping_path(m).exists()]
