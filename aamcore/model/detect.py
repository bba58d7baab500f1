"""Face detection (OpenCV's Haar cascade) and placing a mean shape in a face box.

The box of a Haar detector does not hug the 68 iBUG points (it is square and sits
higher than the chin), so the box-to-shape mapping is calibrated on the training
annotations when a model is built (:func:`calibrate_box`), and :func:`place_shape`
applies it.  Without a calibration a default measured on frontal faces is used.
"""

from __future__ import annotations

import functools

import cv2
import numpy as np

from aamcore.model.shape import align_similarity, apply_similarity

#: (scale / box width, centre dx / box width, centre dy / box height, rotation):
#: a mean shape of unit RMS radius placed in a frontal Haar box (measured on GRID s1).
DEFAULT_CALIBRATION = np.array([0.33, 0.0, 0.12, 0.0])


@functools.lru_cache(maxsize=1)
def _cascade() -> cv2.CascadeClassifier:
    # cv2.data (the folder of the bundled cascades) is missing from OpenCV's type stubs.
    folder = cv2.data.haarcascades  # type: ignore[attr-defined]
    c = cv2.CascadeClassifier(folder + "haarcascade_frontalface_default.xml")
    if c.empty():  # pragma: no cover - broken OpenCV install
        raise RuntimeError("OpenCV's frontal-face Haar cascade could not be loaded")
    return c


def detect_faces(image: np.ndarray, min_size: int | None = None) -> np.ndarray:
    """All frontal faces in an RGB (or grey) image, ``(K, 4)`` as ``(left, top, right, bottom)``."""
    grey = image if image.ndim == 2 else cv2.cvtColor(np.ascontiguousarray(image), cv2.COLOR_RGB2GRAY)
    grey = cv2.equalizeHist(grey.astype(np.uint8))
    if min_size is None:
        min_size = max(24, min(grey.shape[:2]) // 8)
    found = _cascade().detectMultiScale(grey, scaleFactor=1.1, minNeighbors=5, minSize=(min_size, min_size))
    r = np.asarray(found, dtype=np.float64).reshape(-1, 4)
    r[:, 2:] += r[:, :2]
    return r


def detect_face(image: np.ndarray):
    """The largest frontal face in ``image``.

    Parameters
    ----------
    image : (H, W, 3) uint8 RGB ndarray

    Returns
    -------
    tuple of float or None
        ``(left, top, right, bottom)`` in pixels, or None when no face is found.
    """
    r = detect_faces(image)
    if len(r) == 0:
        return None
    area = (r[:, 2] - r[:, 0]) * (r[:, 3] - r[:, 1])
    return tuple(float(v) for v in r[int(area.argmax())])


def _unit(mean: np.ndarray) -> np.ndarray:
    c = mean - mean.mean(0)
    return c / np.sqrt((c**2).sum(1).mean())


def calibrate_box(images, shapes, mean: np.ndarray, max_frames: int = 8) -> np.ndarray:
    """Calibrate the box-to-shape mapping on annotated frames.

    Detects faces in up to ``max_frames`` evenly spread frames and averages the similarity
    that takes the unit-size mean shape onto each frame's annotation, relative to the box.

    Returns
    -------
    (4,) ndarray
        ``(scale / box width, dx / box width, dy / box height, rotation)``; the default when
        no face is detected in any frame.
    """
    unit = _unit(mean)
    n = len(images)
    pick = np.unique(np.linspace(0, n - 1, min(n, max_frames)).round().astype(int))
    rows = []
    for i in pick:
        box = detect_face(images[i])
        if box is None:
            continue
        left, top, right, bottom = box
        w, h = right - left, bottom - top
        s, a, tx, ty = align_similarity(unit, np.asarray(shapes[i], dtype=np.float64))
        rows.append([s / w, (tx - (left + right) / 2) / w, (ty - (top + bottom) / 2) / h, a])
    if not rows:
        return DEFAULT_CALIBRATION.copy()
    return np.median(np.asarray(rows), axis=0)


def place_shape(mean_shape: np.ndarray, box, calibration=None) -> np.ndarray:
    """The mean shape placed in a face box.

    Parameters
    ----------
    mean_shape : (n, 2) ndarray
        Mean shape (any position and size).
    box : (left, top, right, bottom)
        Face box, e.g. from :func:`detect_face`.
    calibration : (4,) array, optional
        From :func:`calibrate_box` (a built model keeps it as ``AAM.box_calibration``);
        :data:`DEFAULT_CALIBRATION` if omitted.

    Returns
    -------
    (n, 2) ndarray
        Initial points for fitting.
    """
    c = DEFAULT_CALIBRATION if calibration is None else np.asarray(calibration, dtype=np.float64)
    left, top, right, bottom = (float(v) for v in box)
    w, h = right - left, bottom - top
    sim = (c[0] * w, c[3], (left + right) / 2 + c[1] * w, (top + bottom) / 2 + c[2] * h)
    return apply_similarity(_unit(np.asarray(mean_shape, dtype=np.float64)), sim)
