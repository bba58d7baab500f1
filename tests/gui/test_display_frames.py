"""Frames kept for display: HD frames are shrunk (memory), their landmarks with them."""

from __future__ import annotations

import cv2
import numpy as np

import repo_data
from curator_gui.steps.preview_step import DISPLAY_SIDE
from curator_gui.widgets.tools import display_copy, to_qimage


def qimage_array(q) -> np.ndarray:
    q = q.convertToFormat(q.Format.Format_RGB888)
    a = np.frombuffer(q.constBits(), np.uint8).reshape(q.height(), q.bytesPerLine())
    return a[:, : 3 * q.width()].reshape(q.height(), q.width(), 3).copy()


def test_an_hd_frame_is_kept_at_the_display_size_with_its_landmarks(qapp):
    frame = repo_data.frames("s1", "bbaf2n")[10]
    pts = repo_data.reference("s1", "bbaf2n")[10]
    # The demo frame x3 inside a 1080x1920 portrait: 6.2 MB at full size.
    big = cv2.resize(frame, None, fx=3, fy=3, interpolation=cv2.INTER_CUBIC)
    portrait = cv2.copyMakeBorder(big, 528, 528, 0, 0, cv2.BORDER_REFLECT_101)
    big_pts = (pts + 0.5) * 3 - 0.5 + [0, 528]
    q, p = display_copy(portrait, big_pts, DISPLAY_SIDE)
    assert (q.width(), q.height()) == (540, 960)
    # The landmarks land on the same image content: the shrunk image around a point is the
    # full frame around it, shrunk.
    small = qimage_array(q)
    ref = cv2.resize(portrait, (540, 960), interpolation=cv2.INTER_AREA)
    for i in (36, 45, 48, 54, 8):
        x, y = np.round(p[i]).astype(int)
        assert np.abs(small[y - 3:y + 4, x - 3:x + 4].astype(int) - ref[y - 3:y + 4, x - 3:x + 4]).mean() < 6
    np.testing.assert_allclose(p, (big_pts + 0.5) * 0.5 - 0.5)
    # A small frame is kept as it is, never enlarged.
    q2, p2 = display_copy(frame, pts, DISPLAY_SIDE)
    assert (q2.width(), q2.height()) == (360, 288)
    assert np.array_equal(qimage_array(q2), qimage_array(to_qimage(frame))) and np.array_equal(p2, pts)
