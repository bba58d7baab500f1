"""The independent landmarker of ``transfer_quality.py``: dlib's 68-point shape predictor.

Runs in its own venv (``benchmarks/.quality-venv``; ``transfer_quality.py`` creates it):
dlib (PyPI ``dlib-bin``) and the ``face-recognition-models`` package's
``shape_predictor_68_face_landmarks.dat``, whose licence is non-commercial. It is a
benchmark-only dependency: nothing in ``aamcore`` imports it.

    python _dlib_side.py OUT.npz VIDEO [VIDEO ...]

Writes one ``(n_frames, 68, 2)`` float64 array per video (key = its index, ``"0"``,
``"1"``, ...), 0-based (x, y) pixels, NaN for a frame without a face. The face box: dlib's
HOG frontal detector (upsampled once when the plain pass finds nothing); the largest
detection; a frame without one takes the nearest frame's box. The reference landmarks
of ``../shared/data`` were made the same way, so a perfect transfer scores like the source.
"""

from __future__ import annotations

import sys

import av
import dlib
import face_recognition_models
import numpy as np


def landmark_video(path, detector, predictor) -> np.ndarray:
    with av.open(str(path)) as container:
        images = [f.to_ndarray(format="rgb24") for f in container.decode(video=0)]
    boxes = []
    for img in images:
        dets = detector(img, 0)
        if len(dets) == 0:
            dets = detector(img, 1)
        boxes.append(max(dets, key=lambda r: r.width() * r.height()) if len(dets) else None)
    found = [i for i, b in enumerate(boxes) if b is not None]
    out = np.full((len(images), 68, 2), np.nan)
    for i, img in enumerate(images):
        if not found:
            break
        # A frame without a detection takes the nearest frame's box.
        box = boxes[min(found, key=lambda j: abs(j - i))]
        shape = predictor(img, box)
        out[i] = [[p.x, p.y] for p in shape.parts()]
    return out


def main(argv):
    out, videos = argv[0], argv[1:]
    detector = dlib.get_frontal_face_detector()
    predictor = dlib.shape_predictor(face_recognition_models.pose_predictor_model_location())
    arrays = {str(i): landmark_video(v, detector, predictor) for i, v in enumerate(videos)}
    np.savez(out, **arrays)


if __name__ == "__main__":
    main(sys.argv[1:])
