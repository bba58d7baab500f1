"""Layouts, landmark overlay and streaming export (aamcore.transfer.render)."""

from fractions import Fraction

import av
import numpy as np
import pytest

import transfer_data as td
from aamcore.errors import AamError, Cancelled
from aamcore.io.video.reader import VideoReader, probe
from aamcore.markup import IBUG68
from aamcore.transfer.render import (
    REGION_COLOURS,
    draw_landmarks,
    export_video,
    layout_frame,
    layout_size,
    render_frames,
)


def _face():
    """A synthetic grey frame and a (68, 2) shape spread over it."""
    img, pts = td.scene(0)
    return np.full_like(img, 128), pts


def test_target_layout_is_the_result_and_side_by_side_has_one_height():
    res = np.zeros((288, 360, 3), np.uint8)
    src = np.full((576, 720, 3), 200, np.uint8)
    assert layout_frame("target", src, res) is res
    sbs = layout_frame("side-by-side", src, res)
    assert sbs.shape == (288, 720, 3) and sbs.dtype == np.uint8
    assert (sbs[:, :360] == 200).all() and (sbs[:, 360:] == 0).all()
    assert layout_size("side-by-side", (720, 576), (360, 288)) == (720, 288)
    assert layout_size("target", (720, 576), (360, 288)) == (360, 288)
    narrow = layout_frame("side-by-side", np.zeros((100, 50, 3), np.uint8), res)
    assert narrow.shape == (288, 144 + 360, 3)


def test_unknown_layout_or_missing_source_raise():
    res = np.zeros((10, 10, 3), np.uint8)
    with pytest.raises(AamError, match="layout"):
        layout_frame("grid", res, res)
    with pytest.raises(AamError, match="source"):
        layout_frame("side-by-side", None, res)


def _near(img, p, colour, r=1):
    """Whether a pixel within r of point p is mostly ``colour``."""
    x, y = int(round(p[0])), int(round(p[1]))
    patch = img[y - r:y + r + 1, x - r:x + r + 1].reshape(-1, 3).astype(int)
    c = np.array(colour)
    return (np.abs(patch - c).sum(1) < 60).any()


def test_overlay_colours_follow_fig_1_and_are_anti_aliased():
    img, pts = _face()
    out = draw_landmarks(img, pts)
    assert out.dtype == np.uint8 and out.shape == img.shape
    assert (img == 128).all()  # drawn on a copy
    # A point on each region: an eye corner (upper), a lip corner (lower), the nose base (shared).
    assert _near(out, pts[36], REGION_COLOURS["upper"])
    assert _near(out, pts[48], REGION_COLOURS["lower"])
    assert _near(out, pts[33], REGION_COLOURS["shared"])
    # Middle of a lower-face line (jaw 6-7) is green, of an upper one (brow 18-19) red.
    assert _near(out, (pts[6] + pts[7]) / 2, REGION_COLOURS["lower"])
    assert _near(out, (pts[18] + pts[19]) / 2, REGION_COLOURS["upper"])
    # Anti-aliasing: many pixels partly blended between the grey and a line colour.
    changed = np.abs(out.astype(int) - 128).sum(2)
    full = np.min([np.abs(out.astype(int) - np.array(c)).sum(2) for c in REGION_COLOURS.values()], axis=0)
    assert ((changed > 20) & (full > 60)).sum() > 50
    # NaN landmarks (a lost frame) draw nothing.
    assert np.array_equal(draw_landmarks(img, np.full((68, 2), np.nan)), img)


def test_every_markup_line_gets_a_region_colour():
    from aamcore.transfer.render import _line_region

    regions = {_line_region(i, j, IBUG68) for i, j in IBUG68.lines}
    assert regions == {"upper", "lower"}  # no line joins two shared points in iBUG 68
    assert _line_region(2, 3, IBUG68) == "lower" and _line_region(30, 33, IBUG68) == "upper"


class _Res:
    def __init__(self, image, points):
        self.image, self.points = image, points


def test_render_frames_side_by_side_with_overlay():
    img, pts = _face()
    results = [_Res(img, pts)] * 3
    out = list(render_frames(results, [(img, pts)] * 3, layout="side-by-side", overlay=True))
    assert len(out) == 3 and out[0].shape == (img.shape[0], 2 * img.shape[1], 3)
    assert not np.array_equal(out[0][:, img.shape[1]:], img)  # landmarks drawn on the result
    plain = list(render_frames(results, layout="target"))
    assert np.array_equal(plain[0], img)
    with pytest.raises(AamError, match="source"):
        list(render_frames(results, layout="side-by-side"))
    with pytest.raises(AamError, match="fewer"):
        list(render_frames(results, [img], layout="side-by-side"))


def _audio_seconds(path):
    with av.open(str(path)) as c:
        s = c.streams.audio[0]
        n = sum(f.samples for f in c.decode(s))
        return n / s.codec_context.sample_rate


def test_export_reads_back_with_frames_fps_and_audio(tmp_path):
    src = td.project().clip_path(td.SOURCE, td.UNSEEN)
    info = probe(src)
    n = 30
    frames = (np.full((info.height, info.width, 3), (i * 8) % 256, np.uint8) for i in range(n))
    calls = []
    out = tmp_path / "out.mp4"
    written = export_video(frames, out, info.fps, audio_from=src, total=n,
                           progress=lambda d, t: calls.append((d, t)))
    assert written == n and calls[-1] == (n, n) and len(calls) >= n
    back = probe(out)
    assert back.n_frames == n and back.fps == pytest.approx(info.fps)
    assert (back.width, back.height) == (info.width, info.height) and back.has_audio
    assert _audio_seconds(out) == pytest.approx(n / info.fps, abs=0.05)
    with VideoReader(out) as r:
        assert abs(int(r[20].mean()) - 160) <= 3  # the frames are the ones we wrote


def test_export_unknown_length_cancel_and_empty(tmp_path):
    frames = (np.zeros((16, 16, 3), np.uint8) for _ in range(5))
    calls = []
    assert export_video(frames, tmp_path / "a.mp4", Fraction(25), progress=lambda d, t: calls.append((d, t))) == 5
    assert all(d < t for d, t in calls[:-1]) and calls[-1] == (5, 5)
    assert not probe(tmp_path / "a.mp4").has_audio

    def stop(done, total):
        if done == 3:
            raise Cancelled()

    with pytest.raises(Cancelled):
        export_video((np.zeros((16, 16, 3), np.uint8) for _ in range(10)), tmp_path / "b.mp4", 25,
                     progress=stop)
    assert not (tmp_path / "b.mp4").exists() and not list(tmp_path.glob(".b.mp4*"))
    with pytest.raises(AamError, match="no frames"):
        export_video(iter([]), tmp_path / "c.mp4", 25)


def test_export_encodes_behind_and_a_bad_frame_stops_it(tmp_path):
    # Frames are encoded on a second thread: every one arrives, in order.
    frames = [np.full((32, 32, 3), 8 * i, np.uint8) for i in range(20)]
    assert export_video(iter(frames), tmp_path / "a.mp4", 25) == 20
    with VideoReader(tmp_path / "a.mp4") as r:
        assert [abs(int(r[i].mean()) - 8 * i) <= 2 for i in range(20)] == [True] * 20
    # A frame the encoder refuses (wrong size) is an error in the caller's thread, with
    # no partial file left, and the producer is not left waiting on a full queue.
    made = []

    def bad():
        for i in range(50):
            made.append(i)
            yield np.zeros((16, 16, 3) if i != 2 else (8, 8, 3), np.uint8)

    with pytest.raises(ValueError, match="frame must be"):
        export_video(bad(), tmp_path / "b.mp4", 25)
    assert not (tmp_path / "b.mp4").exists() and not list(tmp_path.glob(".b.mp4*"))
    assert len(made) < 10


def test_transfer_video_side_by_side_streams_one_frame_per_source_frame(tmp_path):
    from aamcore.transfer.render import transfer_video

    frames, pts = td.source_clip(td.UNSEEN)
    src = td.project().clip_path(td.SOURCE, td.UNSEEN)
    scene = [td.scene(i) for i in range(4)]  # shorter than the source: held on its last frame
    out = tmp_path / "sbs.mp4"
    n = transfer_video(td.transfer("sparse"), iter(frames[:12]), iter(pts[:12]), iter(scene), out, 25,
                       layout="side-by-side", overlay=True, audio_from=src, total=12)
    info = probe(out)
    assert n == 12 and info.n_frames == 12 and (info.width, info.height) == (720, 288) and info.has_audio
    assert _audio_seconds(out) == pytest.approx(12 / 25, abs=0.05)
    with VideoReader(out) as r:
        left = r[5][:, :360].astype(int)
    assert np.abs(left - frames[5]).mean() < 12  # the source (with its overlay) on the left
    plain = tmp_path / "t.mp4"
    assert transfer_video(td.transfer("sparse"), iter(frames[:3]), iter(pts[:3]), scene[0], plain, 25) == 3
    assert (probe(plain).width, probe(plain).height) == (360, 288)
