"""An unseen demo clip as other cameras write it (issue 13, "any footage"): a 1080x1920
phone portrait, 60 fps, 29.97 fps in a QuickTime file.  Each file is probed as written,
decodes frame-accurately, and tracks as well as the original clip (NME against the
reference landmarks moved by the same transform).  ``benchmarks/footage.py`` does the same
on the wild clips through the CLI."""

from __future__ import annotations

from fractions import Fraction

import av
import cv2
import numpy as np
import pytest

import aam_data as D
import demo_protocol
from aamcore.fitting.measures import nme
from aamcore.fitting.tracking import track_clip
from aamcore.io.video.reader import VideoReader, probe

CLIP = "lrbr4n"  # unseen: no frame of it built the model


def write(path, frames, fps, container):
    with av.open(str(path), "w", format=container) as out:
        s = out.add_stream("libx264", rate=fps)
        s.height, s.width = frames[0].shape[:2]
        s.pix_fmt, s.options = "yuv420p", {"crf": "16", "preset": "veryfast"}
        for i, f in enumerate(frames):
            frame = av.VideoFrame.from_ndarray(f, format="rgb24")
            frame.pts, frame.time_base = i, 1 / fps
            for p in s.encode(frame):
                out.mux(p)
        for p in s.encode(None):
            out.mux(p)


def portrait(frames, points):
    """x3 (a ~300 px face), then reflected into 1080x1920: the centre of a phone's frame."""
    big = [cv2.resize(f, None, fx=3, fy=3, interpolation=cv2.INTER_CUBIC) for f in frames]
    h, w = big[0].shape[:2]
    top, left = (1920 - h) // 2, (1080 - w) // 2  # w = 1080: no sideways padding
    out = [cv2.copyMakeBorder(b, top, 1920 - h - top, left, 1080 - w - left, cv2.BORDER_REFLECT_101) for b in big]
    return out, (points + 0.5) * 3 - 0.5 + [left, top]


VARIANTS = {
    # name: (suffix, container, fps, transform)
    "portrait_1080x1920": (".mp4", "mp4", Fraction(30), portrait),
    "60fps": (".mp4", "mp4", Fraction(60), lambda f, p: ([x for x in f for _ in range(2)], np.repeat(p, 2, 0))),
    "mov_29.97": (".mov", "mov", Fraction(30000, 1001), lambda f, p: (list(f), p)),
}


@pytest.fixture(scope="module")
def original():
    fr, lm = D.frames("s1", CLIP), D.landmarks("s1", CLIP)
    return fr, lm, nme(track_clip(D.model("s1"), fr, None, "sic").points, lm)


@pytest.mark.parametrize("name", list(VARIANTS))
def test_a_clip_as_other_cameras_write_it_probes_decodes_and_tracks_as_the_original(tmp_path, original, name):
    suffix, container, fps, transform = VARIANTS[name]
    fr, lm, e_orig = original
    frames, ref = transform(fr, lm)
    path = tmp_path / f"{name}{suffix}"
    write(path, frames, fps, container)
    info = probe(path)
    assert (info.width, info.height, info.n_frames) == (frames[0].shape[1], frames[0].shape[0], len(frames))
    assert info.fps == pytest.approx(float(fps), rel=1e-6)
    with VideoReader(path) as r:
        decoded = list(r.iter_frames())
        for i in (len(frames) - 1, 3, len(frames) // 2):  # random access equals the sequential decode
            assert np.array_equal(r[i], decoded[i])
    tr = track_clip(D.model("s1"), decoded, None, "sic")
    assert np.isfinite(tr.points).all() and not tr.lost.any()
    e = nme(tr.points, ref)
    # The same face as the original clip: the same accuracy (x264 at crf 16 and, for the
    # portrait, a face scaled x3 and back move it by a few thousandths at most).
    assert e.mean() < e_orig.mean() + 0.002, (e.mean(), e_orig.mean())
    assert e.max() < 0.03, e.max()


def test_the_demo_clip_used_here_is_unseen():
    clips, _, unseen = demo_protocol.SUBJECTS["s1"]
    assert CLIP in unseen and CLIP not in clips
