"""The independent landmarker of ``transfer_quality.py``: dlib's 68-point shape predictor.

Runs in its own venv (``benchmarks/.quality-venv``; ``transfer_quality.py`` creates it):
dlib (PyPI ``dlib-bin``) and the ``face-recognition-models`` package's
``shape_predictor_68_face_landmarks.dat``, whose licence is non-commercial. It is a
benchmark-only dependency: nothing in ``aamcore`` imports it.

    python _dlib_side.py OUT.npz VIDEO[@SEED] [VIDEO[@SEED] ...]

Writes one ``(n_frames, 68, 2)`` float64 array per video (key = its index, ``"0"``,
``"1"``, ...), 0-based (x, y) pixels, NaN for a frame without a face. The face box is
found as the reference landmarks of ``../shared/data`` were made (their ``source``
field): dlib's HOG frontal detector upsampled once, on a copy scaled to at most 640 px;
the largest detection; a frame without one takes the previous frame's box (the first
found before any). So a source clip run through this script gives its reference
landmarks exactly (every signal at r = 1); written through the export's codec first, it
does not (``transfer_quality.py``'s ``copy`` ceiling). ``VIDEO@SEED`` landmarks the video
with Gaussian noise of one grey level added to every frame (numpy's generator seeded with
SEED, rounded back to 8 bits): the measure's own spread, see ``dithered``.

Why it matters (issue 17, docs/TRANSFER.md "Where the mouth width is lost"): an earlier
version ran the detector without upsampling first. Its boxes differ from the
reference's by a few pixels, the predictor's points by 0.3-0.4 px on average, and on the
source clips themselves (no transfer, no codec) the mouth width, whose standard
deviation is about one pixel, followed the reference at r 0.85 (bbaf2n) and 0.66
(lrbr4n) only. And PyAV's frames are copied to contiguous arrays: on a strided view (a
480 px wide frame's padded rows) dlib 20's detector found a face on the first call only.
"""

from __future__ import annotations

import sys

import numpy as np

# dlib, face_recognition_models and av are imported where they are used, so that the
# box rules below can be tested from the project's own venv (tests/transfer/test_quality.py).


def detection_scale(height: int, width: int, max_side: int = 640) -> float:
    """Scale of the copy the detector runs on: at most ``max_side`` pixels, never enlarged."""
    return min(1.0, max_side / max(height, width))


def held_boxes(boxes: list) -> list:
    """Each frame's box: its own detection, else the previous frame's (the first found before any).

    The rule of the reference landmarks (their ``source`` field: "where no face was
    detected the previous frame's box is used"). All None when no frame has a face.
    """
    found = [b for b in boxes if b is not None]
    last = found[0] if found else None
    out = []
    for b in boxes:
        last = b if b is not None else last
        out.append(last)
    return out


def detect(img, detector, max_side: int = 640):
    """The largest face box (upsample 1, on a copy scaled to at most ``max_side``), or None."""
    import dlib

    h, w = img.shape[:2]
    scale = detection_scale(h, w, max_side)
    small = img
    if scale < 1.0:  # (HD clips only; every export the benchmark measures is at most 640 px)
        small = dlib.resize_image(np.ascontiguousarray(img), round(h * scale), round(w * scale))
    dets = detector(small, 1)
    if len(dets) == 0:
        return None
    b = max(dets, key=lambda r: r.width() * r.height())
    if scale == 1.0:
        return b
    return dlib.rectangle(*(round(v / scale) for v in (b.left(), b.top(), b.right(), b.bottom())))


def dithered(img: np.ndarray, seed: int) -> np.ndarray:
    """``img`` plus Gaussian noise of one grey level (seeded), rounded and clipped to uint8.

    Why: the predictor's regression trees compare pixel pairs, so a change of one grey level
    moves its points by a few tenths of a pixel. The same pipeline on two CPUs (OpenBLAS's
    Haswell and SkylakeX kernels) gave exports that differ by less than that and scores that
    differ by up to 0.12 (mouth width, bbaf2n). Scoring a few dithered copies shows how much
    of a score is the measure's own noise.
    """
    noise = np.random.default_rng(seed).normal(0.0, 1.0, img.shape)
    return np.ascontiguousarray(np.clip(np.rint(img + noise), 0, 255).astype(np.uint8))


def landmark_video(path, detector, predictor, seed: int | None = None) -> np.ndarray:
    import av

    with av.open(str(path)) as container:
        # Contiguous copies: PyAV's frames of a width whose rows are padded (480 px) are
        # strided views, and dlib 20's detector found a face in such a view on the first
        # call only (0 faces in all 250 frames of a wild export).
        images = [np.ascontiguousarray(f.to_ndarray(format="rgb24")) for f in container.decode(video=0)]
    if seed is not None:
        images = [dithered(img, seed * 100003 + i) for i, img in enumerate(images)]
    boxes = held_boxes([detect(img, detector) for img in images])
    out = np.full((len(images), 68, 2), np.nan)
    for i, (img, box) in enumerate(zip(images, boxes, strict=True)):
        if box is None:
            break
        shape = predictor(img, box)
        out[i] = [[p.x, p.y] for p in shape.parts()]
    return out


def main(argv):
    import dlib
    import face_recognition_models

    out, videos = argv[0], argv[1:]
    detector = dlib.get_frontal_face_detector()
    predictor = dlib.shape_predictor(face_recognition_models.pose_predictor_model_location())
    arrays = {}
    for i, v in enumerate(videos):
        path, _, seed = v.partition("@")
        arrays[str(i)] = landmark_video(path, detector, predictor, int(seed) if seed else None)
    np.savez(out, **arrays)


if __name__ == "__main__":
    main(sys.argv[1:])
