"""Correspondence (METHOD §4): reference frames, Expression Images, the SSIM matrix,
candidate target frames and the accepted pairs."""

from __future__ import annotations

import hashlib
from collections import Counter
from dataclasses import dataclass

import numpy as np

from aamcore.correspondence import expression, pairs
from aamcore.correspondence.ssim import ssim_matrix
from aamcore.errors import AamError, ProjectError
from aamcore.project.project import format_frame_id, parse_frame_id
from aamcore.project.store import load_pairs, load_ssim, save_pairs, save_ssim
from aamcore.steps.landmarks import frame_landmarks


@dataclass
class ExpressionData:
    """A subject's training frames and their expressions (METHOD §4).

    Attributes
    ----------
    frame_ids : list of (clip, index)
        Frames of the training clips that have landmarks (annotated or tracked).
    points : (N, 68, 2) ndarray
    distances : (N, 6) ndarray
        The distance vector of each frame.
    reference : (clip, index)
        The reference frame used (the chosen one, else the suggestion).
    dbar : (N, 6) ndarray
        Distances normalised by the reference frame's (Eq. 8).
    images : (N, s, s) ndarray
        Expression Images in [0, 1] (the library's default size unless asked).
    """

    frame_ids: list
    points: np.ndarray
    distances: np.ndarray
    reference: tuple
    dbar: np.ndarray
    images: np.ndarray

    def row(self, frame_id) -> int:
        """Row of a frame id (AamError if the frame is not among them)."""
        try:
            return self.frame_ids.index((frame_id[0], int(frame_id[1])))
        except ValueError:
            raise AamError(f"frame {frame_id[0]}:{frame_id[1]} is not a training frame with landmarks") from None


def training_landmarks(project, subject):
    """Landmarks of every frame of a subject's training clips that has them.

    Returns
    -------
    frame_ids : list of (clip, index)
    points : (N, 68, 2) ndarray
    """
    ids, pts = [], []
    for clip in project.training_clips(subject):
        p, kind = frame_landmarks(project, subject, clip)
        ok = np.flatnonzero(kind != "")
        ids += [(clip, int(i)) for i in ok]
        pts.append(p[ok])
    if not ids:
        raise ProjectError(f"{project.root}: subject {subject!r} has no annotated frame; annotate some first")
    return ids, np.concatenate(pts)


def suggest_reference(project, subject):
    """The suggested reference frame ``(clip, index)``: the widest inner-lip opening
    among frames with the eyes open at least as wide as usual (see
    :func:`aamcore.correspondence.expression.suggest_reference`)."""
    ids, pts = training_landmarks(project, subject)
    return ids[expression.suggest_reference(pts)]


def expression_data(project, subject, size: int | None = None) -> ExpressionData:
    """Distance vectors, normalised distances and Expression Images of a subject's training frames."""
    ids, pts = training_landmarks(project, subject)
    d = expression.distance_vector(pts)
    ref = project.reference_frame(subject)
    if ref is None or ref not in ids:
        ref = suggest_reference(project, subject)
    dbar = expression.normalised_distances(d, d[ids.index(ref)])
    images = expression.expression_image(dbar) if size is None else expression.expression_image(dbar, size=size)
    return ExpressionData(ids, pts, d, ref, dbar, images)


@dataclass
class SsimMatrix:
    """SSIM of every source training frame's EI against every target's."""

    matrix: np.ndarray
    source_ids: list
    target_ids: list


def compute_ssim(project, progress=None, *, source=None, target=None) -> SsimMatrix:
    """The SSIM matrix of source x target training EIs, cached in the project.

    The cache is keyed by a digest of both subjects' EIs, so it is recomputed
    only when landmarks or reference frames change.
    """
    source = source or expression_data(project, project.source)
    target = target or expression_data(project, project.target)
    key = hashlib.sha256(source.images.tobytes() + target.images.tobytes()).hexdigest()
    cached = load_ssim(project, key)
    if cached is not None:
        return SsimMatrix(*cached)
    S = ssim_matrix(source.images, target.images, data_range=1.0, progress=progress)
    save_ssim(project, key, S, source.frame_ids, target.frame_ids)
    return SsimMatrix(S, source.frame_ids, target.frame_ids)


@dataclass
class Candidates:
    """Candidate target frames per source frame (SD >= delta), best first."""

    delta: float
    top_k: int
    source_ids: list
    target_ids: list
    indices: np.ndarray  # (N, K) target rows, -1 = none
    scores: np.ndarray  # (N, K)
    counts: np.ndarray  # (N,)


def candidates(project, delta=None, top_k: int = 5, progress=None, ssim: SsimMatrix | None = None) -> Candidates:
    """Candidates of every source training frame (delta from the data when None)."""
    ssim = ssim or compute_ssim(project, progress)
    if delta is None:
        delta = pairs.default_delta(ssim.matrix, top_k)
    idx, sc, counts = pairs.candidates(ssim.matrix, float(delta), top_k)
    return Candidates(float(delta), int(top_k), ssim.source_ids, ssim.target_ids, idx, sc, counts)


def auto_accept(project, max_pairs: int = 100, progress=None, replace: bool = True,
                agreement=pairs.NO_AGREEMENT):
    """The automatic mode: accept up to ``max_pairs`` pairs covering the source's expressions.

    Each chosen source frame gets the target whose EI is most alike (SSIM), or, with
    ``agreement`` weights (e.g. ``pairs.WIDTH_AGREEMENT``), whose eye and lip openings,
    mouth width and chin (``expression.agreement_features``) also agree as z-scores (see
    :func:`aamcore.correspondence.pairs.auto_pairs`; default: SSIM alone).

    With ``replace`` (default) earlier automatic pairs are dropped first;
    pairs a person accepted are kept and their source frames are not re-paired.
    """
    source = expression_data(project, project.source)
    target = expression_data(project, project.target)
    ssim = compute_ssim(project, progress, source=source, target=target)
    accepted = load_pairs(project)
    if replace:
        for p in [p for p in accepted if p.how == "auto"]:
            accepted.reject(p.source)
    manual = {p.source for p in accepted}
    rows = [k for k, fid in enumerate(ssim.source_ids) if fid not in manual]
    chosen = pairs.auto_pairs(
        ssim.matrix[rows], source.dbar[rows], max_pairs=max_pairs,
        source_ids=[ssim.source_ids[k] for k in rows],
        features=(expression.agreement_features(source.points[rows]),
                  expression.agreement_features(target.points)),
        agreement=agreement,
    )
    for r, j in chosen:
        i = rows[r]
        accepted.accept(ssim.source_ids[i], ssim.target_ids[j], ssim=float(ssim.matrix[i, j]), how="auto")
    save_pairs(project, accepted)
    return accepted


#: The largest share of the pairs one target frame may take before :func:`pair_warnings` warns.
PAIR_SHARE_WARN = 0.3


def busiest_target(accepted) -> tuple:
    """``(target frame id, its pairs, all pairs, target frames used)`` of the target frame
    most pairs use (``(None, 0, 0, 0)`` without pairs)."""
    counts = Counter(p.target for p in accepted)
    if not counts:
        return None, 0, 0, 0
    target, k = max(counts.items(), key=lambda kv: (kv[1], str(kv[0])))
    return target, k, sum(counts.values()), len(counts)


def pair_warnings(project, accepted=None) -> list:
    """Warnings about what the accepted pairs can teach the mappings.

    When one target frame takes more than :data:`PAIR_SHARE_WARN` of the pairs (at least
    10 pairs), the target's frames show few of the source's expressions: each source frame
    found the same nearest target, and the maps learn that one face (the d19 -> s18 review:
    48 of 103 pairs on one frame; the demo's largest share is 14 %, the wild benchmark
    pair's 22 %). ``accepted``: the pairs, when the caller has them (else read).
    """
    accepted = load_pairs(project) if accepted is None else accepted
    target, k, n, used = busiest_target(accepted)
    if n < 10 or k <= PAIR_SHARE_WARN * n:
        return []
    return [f"{k} of the {n} accepted pairs ({k / n:.0%}) use one {project.target} frame, "
            f"{format_frame_id(target)}, and {used} {project.target} frames are used in all: the "
            f"{project.target} frames show few of {project.source}'s expressions, so the mappings learn "
            f"little more than that one face. Add {project.target} footage with varied expressions "
            "(speech, smiles, blinks), annotate a few of those frames, rebuild and track, then choose again."]


def parse_pair(text: str):
    """Parse ``SRC_CLIP:I=TGT_CLIP:J`` into two frame ids."""
    left, sep, right = str(text).partition("=")
    if not sep:
        raise AamError(f"pair {text!r}: expected SRC_CLIP:I=TGT_CLIP:J, e.g. pripzn:12=priazn:30")
    return parse_frame_id(left), parse_frame_id(right)
