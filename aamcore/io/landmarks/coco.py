"""COCO keypoints JSON landmark files.

``images``, ``annotations`` (``keypoints`` = ``[x, y, v] * 68``, ``v = 2``) and one category
``face`` with the iBUG-68 point names and a 1-based skeleton.  Keypoints are pixel indices
(the convention detectron2 documents for COCO), so they are written unshifted.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from aamcore.io.atomic import atomic_write_text
from aamcore.io.landmarks.validation import (
    KINDS,
    N_POINTS,
    LandmarkEntry,
    _check_entries,
    _fail,
    _load_json,
    _numbers,
    _read_bytes,
    validate_points,
)
from aamcore.markup import IBUG68

__all__ = ["read_coco", "write_coco"]


def _coco_category() -> dict:
    return {
        "id": 1,
        "name": "face",
        "supercategory": "face",
        "keypoints": list(IBUG68.point_names),
        "skeleton": (IBUG68.lines + 1).tolist(),  # COCO's skeleton is 1-based
    }


def write_coco(path, entries) -> Path:
    """Write entries as a COCO keypoints JSON file.

    One ``images`` item per distinct image (``file_name`` = the entry's
    ``image``, or ``"clip:frame"`` for video frames, with extra ``clip`` and
    ``frame`` fields); one annotation per entry, ``keypoints`` =
    ``[x, y, 2] * 68``, an extra ``kind`` field, and ``bbox``
    ``[left, top, width, height]`` from the entry's box (or its points).
    """
    entries = _check_entries(path, entries)
    images: list[dict] = []
    annotations: list[dict] = []
    ids: dict[str, int] = {}
    for k, e in enumerate(entries):
        if e.image:
            key = e.image
        elif e.clip is not None and e.frame is not None:
            key = f"{e.clip}:{int(e.frame)}"
        else:
            key = f"entry:{k}"
        if key not in ids:
            ids[key] = len(ids) + 1
            img = {"id": ids[key], "file_name": key}
            if e.image_size:
                img["width"], img["height"] = int(e.image_size[0]), int(e.image_size[1])
            if e.clip is not None:
                img["clip"] = e.clip
            if e.frame is not None:
                img["frame"] = int(e.frame)
            images.append(img)
        if e.box is not None:
            left, top, right, bottom = (float(v) for v in np.asarray(e.box, dtype=np.float64))
        else:
            (left, top), (right, bottom) = e.points.min(axis=0), e.points.max(axis=0)
        kp = np.column_stack([e.points, np.full(N_POINTS, 2.0)])
        annotations.append(
            {
                "id": k + 1,
                "image_id": ids[key],
                "category_id": 1,
                "keypoints": [float(v) if j % 3 < 2 else 2 for j, v in enumerate(kp.ravel())],
                "num_keypoints": N_POINTS,
                "bbox": [float(left), float(top), float(right - left + 1), float(bottom - top + 1)],
                "area": float((right - left + 1) * (bottom - top + 1)),
                "iscrowd": 0,
                "kind": e.kind,
            }
        )
    doc = {"images": images, "annotations": annotations, "categories": [_coco_category()]}
    return atomic_write_text(path, json.dumps(doc, allow_nan=False) + "\n")


_COCO_WHAT = "COCO keypoints JSON (images, annotations with 68 x [x, y, v] keypoints)"


def read_coco(path, image_size=None) -> list:
    """Read a COCO keypoints JSON file of 68-point faces.

    Returns
    -------
    list of LandmarkEntry
        One per annotation, with ``image`` (``file_name``), ``box``, and
        ``clip`` / ``frame`` / ``kind`` where the file has them.  A keypoint
        with ``v = 0`` (not labelled) is an error: entries need all 68.
    """
    doc = _load_json(path, _read_bytes(path), _COCO_WHAT)
    if not isinstance(doc, dict) or not isinstance(doc.get("annotations"), list):
        raise _fail(path, f"no 'annotations' list; expected {_COCO_WHAT}")
    images = doc.get("images", [])
    if not isinstance(images, list) or not all(isinstance(i, dict) and "id" in i for i in images):
        raise _fail(path, f"'images' is not a list of objects with an id; expected {_COCO_WHAT}")
    by_id = {}
    for i in images:
        try:
            by_id[i["id"]] = i
        except TypeError:  # an unhashable id
            raise _fail(path, "an image id is not a number or string") from None
    entries = []
    for k, a in enumerate(doc["annotations"]):
        where = f"annotation {k}"
        if not isinstance(a, dict):
            raise _fail(path, f"{where} is not an object; expected {_COCO_WHAT}")
        kp = _numbers(a.get("keypoints"), path, f"{where} keypoints", "68 x [x, y, v]")
        if kp.shape != (3 * N_POINTS,):
            raise _fail(path, f"{where} has {kp.size} keypoint values; expected {3 * N_POINTS} (68 x [x, y, v])")
        kp = kp.reshape(N_POINTS, 3)
        unlabelled = np.flatnonzero(kp[:, 2] == 0)
        if unlabelled.size:
            raise _fail(path, f"{where} point {IBUG68.number(unlabelled[0])} of 68 is not labelled (v = 0); "
                              "expected all 68")
        try:
            img = by_id.get(a.get("image_id"), {})
        except TypeError:
            img = {}
        size = None
        w, h = img.get("width"), img.get("height")
        if isinstance(w, int) and isinstance(h, int) and w > 0 and h > 0:
            size = (w, h)
        points = validate_points(kp[:, :2], path, image_size or size)
        box = None
        if a.get("bbox") is not None:
            b = _numbers(a["bbox"], path, f"{where} bbox", "[left, top, width, height]")
            if b.shape != (4,) or not np.isfinite(b).all():
                raise _fail(path, f"{where} bbox has {b.size} values; expected [left, top, width, height]")
            box = (b[0], b[1], b[0] + b[2] - 1, b[1] + b[3] - 1)
        kind = a.get("kind", "annotation")
        if kind not in KINDS:
            raise _fail(path, f"{where} kind {str(kind)[:20]!r}; expected one of {', '.join(KINDS)}")
        clip, frame, name = img.get("clip"), img.get("frame"), img.get("file_name")
        entries.append(
            LandmarkEntry(
                points,
                image=name if isinstance(name, str) and clip is None else None,
                box=box,
                clip=clip if isinstance(clip, str) else None,
                frame=frame if isinstance(frame, int) and not isinstance(frame, bool) else None,
                kind=kind,
                image_size=size,
            )
        )
    return entries
