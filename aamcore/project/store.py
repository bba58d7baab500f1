"""What the steps store in a project folder, read and written in one place.

The steps (:mod:`aamcore.steps`) and the GUI read and write a project's tracks,
models, mappings, pairs and the SSIM cache only through these functions; the
file formats themselves belong to the types (:class:`~aamcore.fitting.tracking.Track`,
:class:`~aamcore.model.aam.AAM`, :class:`~aamcore.mapping.base.Regressor`,
:class:`~aamcore.correspondence.pairs.PairSet`).
"""

from __future__ import annotations

import json

import numpy as np

from aamcore.correspondence.pairs import PairSet
from aamcore.errors import AamError, FileFormatError, ModelError
from aamcore.fitting.tracking import Track
from aamcore.io.atomic import atomic_save_npz, atomic_write_json
from aamcore.io.npz import Member, NpzFormatError, read_npz
from aamcore.mapping.base import PARTS, Regressor
from aamcore.model.aam import AAM


# ---------------------------------------------------------------------------- tracks
def load_track(project, subject, clip) -> Track | None:
    """The stored track of a clip, or None (FileFormatError if the file is broken)."""
    path = project.track_path(subject, clip)
    if not path.exists():
        return None
    # A track fitted on an older version of the video (or with a model made from one) is
    # never used silently (docs/RELIABILITY.md).
    project.require_fresh([path], f"the track of {subject}/{clip}")
    return Track.load(path, project.clip(subject, clip).n_frames)


def save_track(project, subject, clip, track: Track, inputs: dict | None = None) -> None:
    """Store a clip's track (atomically), with what it was made from (:func:`track_inputs`).

    Without ``inputs`` an older record is removed: a record never describes another track.
    """
    path = project.track_path(subject, clip)
    track.save(path)
    if inputs is not None:
        record_inputs(path, inputs)
    else:
        inputs_path(path).unlink(missing_ok=True)


# ---------------------------------------------------------------------------- models
def load_model(project, subject) -> AAM:
    """The saved AAM of a subject (ModelError telling to run build if absent)."""
    path = project.model_path(subject)
    if not path.exists():
        raise ModelError(f"{project.root}: subject {subject!r} has no model yet; run 'aamcore build' first")
    project.require_fresh([path], f"the model of {subject}")
    return AAM.load(path)


_MODEL_CACHE: dict = {}


def cached_model(project, subject) -> AAM | None:
    """The subject's AAM (None if not built), loaded once per file version (the GUI asks often)."""
    path = project.model_path(subject)
    if not path.exists():
        return None
    key = (str(path), path.stat().st_mtime_ns)
    aam = _MODEL_CACHE.get(key)
    if aam is None:
        # Keep memory flat: drop older versions of this file, and hold at most the
        # two subjects of one project (plus one spare) at a time.
        for k in [k for k in _MODEL_CACHE if k[0] == key[0]]:
            del _MODEL_CACHE[k]
        while len(_MODEL_CACHE) >= 3:
            del _MODEL_CACHE[next(iter(_MODEL_CACHE))]
        aam = _MODEL_CACHE[key] = load_model(project, subject)
    return aam


# ---------------------------------------------------------------------------- inputs records
# What a model and a track were made from, by content: ``<model>.inputs.json`` beside
# ``models/<subject>.aam.npz`` holds the sha256 of the annotations it was built from, and
# ``<track>.inputs.json`` beside ``tracks/<subject>/<clip>.npz`` the sha256 of the model
# and of the clip's annotations it was tracked with.  The GUI's "out of date" notes
# compare these, not modification times: a project copied with ``cp -r``, unzipped or
# checked out of git gets new times in any order, and its models looked older than
# their annotations.
def annotations_digest(project, subject, clips) -> str:
    """sha256 over the annotation files (names and bytes) of ``clips`` of ``subject``."""
    import hashlib

    h = hashlib.sha256()
    for clip in sorted(clips):
        for i in project.annotated_indices(subject, clip):
            path = project.annotation_path(subject, clip, i)
            h.update(f"{clip}\0{i}\0".encode())
            h.update(path.read_bytes())
            h.update(b"\0")
    return h.hexdigest()


def inputs_path(path):
    """The inputs record beside a model or track file (``x.aam.npz`` -> ``x.aam.inputs.json``)."""
    return path.with_name(path.name.removesuffix(".npz") + ".inputs.json")


def model_inputs(project, subject) -> dict:
    """What a model of ``subject`` built now is built from."""
    return {"annotations": annotations_digest(project, subject, project.training_clips(subject))}


#: ``track_inputs``'s default: read the model file's digest now.
_NOW = "now"


def track_inputs(project, subject, clip, model_digest: str | None = _NOW) -> dict:
    """What a track of ``subject``/``clip`` made now is made from (the model must exist).

    ``model_digest``: the model file's sha256 as the caller read it already (tracking
    reads it before loading the model, so an edit made meanwhile shows as out of date;
    None: there was no model file then).
    """
    from aamcore.project.integrity import file_sha256

    if model_digest == _NOW:
        model_digest = file_sha256(project.model_path(subject))
    return {"model": model_digest, "annotations": annotations_digest(project, subject, [clip])}


def record_inputs(path, inputs: dict) -> None:
    """Write the inputs record of the model or track file at ``path`` (atomically)."""
    atomic_write_json(inputs_path(path), {"version": 1, **inputs})


def recorded_inputs(path) -> dict | None:
    """The inputs record of a model or track file, or None (none written, or unreadable)."""
    try:
        obj = json.loads(inputs_path(path).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    if not isinstance(obj, dict) or obj.get("version") != 1:
        return None
    return {k: v for k, v in obj.items() if k != "version"}


# ---------------------------------------------------------------------------- mappings
def save_mapping(project, method, regs, inputs: dict | None = None) -> None:
    """Store one method's three regressors in ``mappings/<method>.npz``, with what they were
    trained on (``inputs``: :func:`mapping_inputs` taken when the training read its pairs and
    models; taken now when None)."""
    arrays = {}
    for part, reg in regs.items():
        arrays.update({f"{part}.{k}": v for k, v in reg.to_arrays().items()})
    atomic_save_npz(project.mapping_path(method), **arrays)
    record_inputs(project.mapping_path(method), _inputs_of(method, inputs if inputs is not None
                                                            else mapping_inputs(project)))


def mapping_stale(project, method) -> bool:
    """Whether ``method``'s mapping was trained on other pairs or models than the project's
    now (an undo of accepted pairs, a rebuilt model). False without a record (a mapping
    trained before records were kept) or without the mapping."""
    path = project.mapping_path(method)
    recorded = recorded_inputs(path) if path.exists() else None
    return recorded is not None and recorded != mapping_inputs(project, method)


def load_mapping(project, method) -> dict:
    """One method's trained regressors ``{"upper", "lower", "texture"}``."""
    path = project.mapping_path(method)
    if not path.exists():
        raise ModelError(f"{project.root}: no trained '{method}' mapping; run 'aamcore train' first")
    project.require_fresh([path], f"the {method} mapping")
    try:  # the safe reader: no pickle, declared sizes checked before anything is allocated
        arrays = read_npz(path)
    except NpzFormatError as e:
        raise ModelError(f"{path}: cannot read mapping file ({e.reason})") from None
    regs = {}
    for part in PARTS:
        sub = {k.split(".", 1)[1]: v for k, v in arrays.items() if k.startswith(part + ".")}
        if not sub:
            raise ModelError(f"{path}: no {part} mapping in the file")
        regs[part] = Regressor.from_arrays(sub, where=f"{path} ({part})")
    return regs


# ---------------------------------------------------------------------------- pairs
def load_pairs(project) -> PairSet:
    """The accepted pairs of the project (an empty PairSet if none yet)."""
    path = project.pairs_path()
    if not path.exists():
        return PairSet()
    try:
        return PairSet.from_json(json.loads(path.read_text(encoding="utf-8")))
    except (OSError, ValueError, UnicodeDecodeError) as e:
        raise FileFormatError(path, f"not a readable pairs file ({e})") from None
    except AamError as e:
        raise FileFormatError(path, str(e)) from None


def save_pairs(project, pairs) -> None:
    """Store the accepted pairs (atomically)."""
    atomic_write_json(project.pairs_path(), pairs.to_json())


# ---------------------------------------------------------------------------- SSIM cache
def _ids_to_arrays(ids):
    return np.array([c for c, _ in ids], dtype=str), np.array([i for _, i in ids], dtype=np.int64)


def _ids_from_arrays(clips, idx):
    return [(str(c), int(i)) for c, i in zip(clips, idx, strict=True)]


_SSIM_SPEC = {
    "key": Member("U", ()),
    "matrix": Member("f", ("n", "m")),
    "source_clips": Member("U", ("n",)), "source_index": Member("iu", ("n",)),
    "target_clips": Member("U", ("m",)), "target_index": Member("iu", ("m",)),
}


def load_ssim(project, key: str):
    """``(matrix, source_ids, target_ids)`` cached under ``key``, or None (also for a stale
    or damaged cache: it is simply recomputed)."""
    path = project.ssim_path()
    if not path.exists():
        return None
    try:
        z = read_npz(path, _SSIM_SPEC)
    except NpzFormatError:
        return None
    if str(z["key"]) != key:
        return None
    return (z["matrix"], _ids_from_arrays(z["source_clips"], z["source_index"]),
            _ids_from_arrays(z["target_clips"], z["target_index"]))


def save_ssim(project, key: str, matrix, source_ids, target_ids) -> None:
    """Cache an SSIM matrix under ``key`` (atomically)."""
    sc, si = _ids_to_arrays(source_ids)
    tc, ti = _ids_to_arrays(target_ids)
    atomic_save_npz(project.ssim_path(), key=np.array(key), matrix=matrix, source_clips=sc, source_index=si,
                    target_clips=tc, target_index=ti)


# ---------------------------------------------------------------------------- leave-one-out results
def evaluation_path(project):
    """``mappings/leave_one_out.json``: the leave-one-out errors, kept with the mappings."""
    return project.mapping_path("mean").with_name("leave_one_out.json")


def mapping_inputs(project, method: str | None = None) -> dict:
    """What the mappings and their leave-one-out errors depend on: the pairs and both models
    (a fingerprint each; ``integrity.file_sha256``, cached while a file is unchanged).
    ``method="theobald"``: the models only (its maps need no pairs)."""
    from aamcore.project.integrity import file_sha256

    def fp(path):
        return file_sha256(path) if path.exists() else None

    return _inputs_of(method, {"pairs": fp(project.pairs_path()),
                               "models": {s: fp(project.model_path(s)) for s in (project.source, project.target)}})


def _inputs_of(method, inputs: dict) -> dict:
    """What ``method``'s mapping depends on, of the project's ``inputs``: theobald's maps
    are the models' alone (no pairs), so a change of pairs leaves them current."""
    return {k: v for k, v in inputs.items() if not (method == "theobald" and k == "pairs")}


def save_evaluation(project, results: dict, inputs: dict | None = None) -> dict:
    """Store leave-one-out results ``{method: {"shape_rmse", "texture_rmse"}}`` with the mappings.

    Methods evaluated earlier on the same pairs and models are kept; results of other
    inputs are dropped.  ``inputs``: :func:`mapping_inputs` taken when the evaluation read
    its pairs and models (now when None).  Returns the stored results.
    """
    inputs = mapping_inputs(project) if inputs is None else inputs
    old = load_evaluation(project)
    merged = dict(old["results"]) if old is not None and not old["stale"] else {}
    for method, r in results.items():
        merged[method] = {k: (None if r.get(k) is None else float(r[k])) for k in ("shape_rmse", "texture_rmse")}
    atomic_write_json(evaluation_path(project), {"version": 1, "inputs": inputs, "results": merged})
    return merged


def load_evaluation(project) -> dict | None:
    """The stored leave-one-out results, or None: ``{"results": {...}, "stale": bool}``.

    ``stale``: the pairs or a model changed since the results were computed.
    """
    path = evaluation_path(project)
    if not path.exists():
        return None
    try:
        obj = json.loads(path.read_text(encoding="utf-8"))
        results = {str(m): {k: (None if r.get(k) is None else float(r[k])) for k in ("shape_rmse", "texture_rmse")}
                   for m, r in obj["results"].items()}
        inputs = obj.get("inputs")
    except (OSError, ValueError, KeyError, TypeError, AttributeError) as e:
        raise FileFormatError(path, f"not a leave-one-out results file ({type(e).__name__})") from None
    return {"results": results, "stale": inputs != mapping_inputs(project)}
