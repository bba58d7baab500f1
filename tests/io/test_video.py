"""Tests of aamcore.io.video.reader on the demo project's GRID clips and on files transcoded from them."""

from __future__ import annotations

import random
from pathlib import Path

import av
import numpy as np
import pytest

import repo_data
from aamcore.errors import VideoError
from aamcore.io.video.reader import (
    ClipInfo,
    VideoReader,
    VideoWriter,
    probe,
    sample_aspect_ratio,
    variable_frame_times,
)

#: Every clip the demo project ships, as (subject, clip): the list is fixed, so a
#: missing file fails its test instead of silently dropping out of the parametrisation.
GRID = repo_data.demo_clips()
CLIP = repo_data.clip_path("s1", "pripzn")


def plain_decode(path) -> list[np.ndarray]:
    """Every frame of a plain sequential PyAV decode: the reference."""
    with av.open(str(path)) as c:
        return [f.to_ndarray(format="rgb24") for f in c.decode(video=0)]


@pytest.fixture(scope="module")
def clip_frames():
    frames = plain_decode(CLIP)
    for f in frames:
        f.setflags(write=False)  # module-scoped: shared by the tests below, so read-only
    return frames


def transcode(src: Path, dst: Path, fmt: str, codec: str, pix_fmt: str, options: dict) -> None:
    """Re-encode the video of ``src`` into ``dst`` with PyAV."""
    with av.open(str(src)) as inp, av.open(str(dst), "w", format=fmt) as out:
        s = out.add_stream(codec, rate=25)
        s.width, s.height, s.pix_fmt = 360, 288, pix_fmt
        s.options = options
        for f in inp.decode(video=0):
            frame = av.VideoFrame.from_ndarray(f.to_ndarray(format="rgb24"), format="rgb24")
            for p in s.encode(frame):
                out.mux(p)
        for p in s.encode(None):
            out.mux(p)


FORMATS = {
    # name: (suffix, container, codec, pix_fmt, options)
    "h264.mp4": (".mp4", "mp4", "libx264", "yuv420p", {"crf": "18", "g": "10", "bf": "3"}),
    "mjpeg.avi": (".avi", "avi", "mjpeg", "yuvj420p", {}),
    "mpeg4.avi": (".avi", "avi", "mpeg4", "yuv420p", {"g": "10", "bf": "2", "qscale": "3"}),
    "flv1.flv": (".flv", "flv", "flv", "yuv420p", {"g": "10"}),
    # Open GOPs with B-frames: the decoder mislabels the first frame after a seek.
    "mpeg2.mpg": (".mpg", "mpeg", "mpeg2video", "yuv420p", {"g": "10", "bf": "2"}),
}


@pytest.fixture(scope="module")
def transcoded(tmp_path_factory):
    folder = tmp_path_factory.mktemp("transcoded")
    paths = {}
    for name, (suffix, fmt, codec, pix, opts) in FORMATS.items():
        paths[name] = folder / f"{name.split('.')[0]}{suffix}"
        transcode(CLIP, paths[name], fmt, codec, pix, opts)
    return paths


# -- probe and full decode of every GRID clip ---------------------------------


@pytest.mark.parametrize("subject, clip", GRID, ids=[f"{s}/{c}" for s, c in GRID])
def test_every_grid_clip_probes_and_decodes_all_75_frames(subject, clip):
    path = repo_data.clip_path(subject, clip)
    info = probe(path)
    assert isinstance(info, ClipInfo)
    assert (info.n_frames, info.fps, info.width, info.height) == (75, 25.0, 360, 288)
    assert info.has_audio and info.audio_codec == "mp2"
    assert info.duration == pytest.approx(3.0)
    assert info.codec == "mpeg1video"
    with VideoReader(path) as r:
        assert len(r) == 75
        frames = list(r.iter_frames())
    assert len(frames) == 75
    assert all(f.shape == (288, 360, 3) and f.dtype == np.uint8 for f in frames)
    reference = plain_decode(path)
    assert all(np.array_equal(a, b) for a, b in zip(frames, reference, strict=True))


def test_grid_corpus_is_all_there():
    # exactly the demo's clips, no more and no fewer: 8 of s1 and 2 of s23
    on_disk = sorted((p.parent.name, p.stem) for p in (repo_data.DEMO / "clips").glob("*/*.mpg"))
    assert on_disk == sorted(GRID) and len(GRID) == 10


# -- random access -------------------------------------------------------------


@pytest.mark.parametrize("cache_size", [0, 5, 64])
def test_random_access_equals_sequential_decode(clip_frames, cache_size):
    with VideoReader(CLIP, cache_size=cache_size) as r:
        for seed in range(3):
            order = list(range(75)) * 2
            random.Random(seed).shuffle(order)
            for i in order:
                assert np.array_equal(r[i], clip_frames[i]), f"frame {i} (seed {seed})"
        if cache_size == 0:
            assert r.seeks > 50  # really seeking, not decoding from the start each time


def test_scrub_back_and_forth(clip_frames):
    # The GUI's pattern: step forward, step back, jump, step back across a GOP.
    order = [40, 41, 42, 41, 40, 39, 36, 35, 74, 73, 0, 1, 12, 11, 10, 60, 59, 58, 72, 71]
    with VideoReader(CLIP, cache_size=2) as r:
        for i in order:
            assert np.array_equal(r[i], clip_frames[i]), f"frame {i}"


def test_sequential_access_does_not_seek(clip_frames):
    with VideoReader(CLIP, cache_size=0) as r:
        r[0]
        before = r.seeks
        for i in range(1, 75):
            assert np.array_equal(r[i], clip_frames[i])
        assert r.seeks == before


def test_negative_and_out_of_range_indices(clip_frames):
    with VideoReader(CLIP) as r:
        assert np.array_equal(r[-1], clip_frames[74])
        assert np.array_equal(r[-75], clip_frames[0])
        assert np.array_equal(r[np.int64(7)], clip_frames[7])
        for bad in (75, -76, 1000):
            with pytest.raises(IndexError):
                r[bad]
        with pytest.raises(TypeError):
            r[1.5]


def test_returned_frames_are_copies(clip_frames):
    with VideoReader(CLIP) as r:
        a = r[10]
        a[:] = 0
        assert np.array_equal(r[10], clip_frames[10])
        b = next(r.iter_frames(10, 11))  # streamed, but from the cache: a copy too
        b[:] = 0
        assert np.array_equal(r[10], clip_frames[10])
    # Without a cache each frame is decoded afresh: the caller's own array, not copied again.
    with VideoReader(CLIP, cache_size=0) as r:
        a = r[10]
        a[:] = 0
        b = r[10]
        assert b is not a and np.array_equal(b, clip_frames[10]) and b.flags.writeable


def test_cache_stays_bounded(clip_frames):
    with VideoReader(CLIP, cache_size=8) as r:
        for i in range(75):
            r[i]
        assert len(r.cached_indices) == 8
        assert r.cached_indices == list(range(67, 75))  # least recent first
        for i in random.Random(0).sample(range(75), 75):
            r[i]
            assert len(r.cached_indices) <= 8
    with VideoReader(CLIP) as r:
        for i in range(75):
            r[i]
        assert len(r.cached_indices) == 64


def test_cache_is_bounded_in_bytes_for_large_frames(clip_frames):
    """A 4K frame is 25 MB: the cache keeps as many frames as ``cache_bytes`` holds (at
    least one), and random access still equals the sequential decode."""
    nbytes = clip_frames[0].nbytes
    with VideoReader(CLIP, cache_size=64, cache_bytes=3 * nbytes + 10) as r:
        for i in random.Random(2).sample(range(75), 75):
            assert np.array_equal(r[i], clip_frames[i]), f"frame {i}"
            assert 1 <= len(r.cached_indices) <= 3
        r[40], r[41], r[42]
        assert r.cached_indices == [40, 41, 42]
        before = r.seeks
        r[41]
        assert r.seeks == before  # stepping back within the cache costs no seek
    with VideoReader(CLIP, cache_bytes=nbytes // 2) as r:  # under one frame: still one
        r[5], r[6]
        assert r.cached_indices == [6]
    with VideoReader(CLIP) as r:  # the default budget holds 64 GRID frames (0.3 MB each)
        for i in range(75):
            r[i]
        assert len(r.cached_indices) == 64 and 64 * nbytes < r.cache_bytes
    with pytest.raises(ValueError, match="cache_bytes"):
        VideoReader(CLIP, cache_bytes=-1)


def test_large_frames_are_memory_mapped(tmp_path):
    """Opening a clip of 4K frames (25 MB each) has glibc serve blocks that large with
    their own maps (freed ones go back to the system: a 4K track peaked at 3.9-5.1 GB of
    resident memory without it, 0.78 GB with it); the frames decode as written."""
    import sys

    from aamcore.io.video import reader as video

    path = tmp_path / "uhd.mp4"
    frames = [np.full((2160, 3840, 3), v, np.uint8) for v in (40, 200)]
    with av.open(str(path), "w") as out:
        s = out.add_stream("libx264", rate=25)
        s.width, s.height, s.pix_fmt, s.options = 3840, 2160, "yuv420p", {"preset": "ultrafast", "crf": "0"}
        for f in frames:
            for p in s.encode(av.VideoFrame.from_ndarray(f, format="rgb24")):
                out.mux(p)
        for p in s.encode(None):
            out.mux(p)
    with VideoReader(path) as r:
        got = [r[1], r[0]]
    assert np.allclose([np.median(g) for g in got], [200, 40], atol=2) and got[0].shape == (2160, 3840, 3)
    assert 3 * 3840 * 2160 >= video.LARGE_FRAME_BYTES
    if sys.platform.startswith("linux"):  # glibc here and in CI
        assert video._MAPPED is True


def test_iter_frames_streams_without_caching(clip_frames):
    with VideoReader(CLIP, cache_size=16) as r:
        assert all(np.array_equal(a, b) for a, b in zip(r.iter_frames(), clip_frames, strict=True))
        assert r.cached_indices == []
        part = list(r.iter_frames(20, 31))
        assert len(part) == 11
        assert all(np.array_equal(a, b) for a, b in zip(part, clip_frames[20:31], strict=True))
        assert len(list(r.iter_frames(-5))) == 5
        assert list(r.iter_frames(50, 50)) == []


def test_closed_reader_refuses_access():
    r = VideoReader(CLIP)
    r.close()
    r.close()
    with pytest.raises(ValueError):
        r[0]


# -- other containers and codecs -----------------------------------------------


@pytest.mark.parametrize("name", list(FORMATS))
def test_transcoded_formats(transcoded, clip_frames, name):
    path = transcoded[name]
    reference = plain_decode(path)
    assert len(reference) == 75
    info = probe(path)
    assert (info.n_frames, info.width, info.height) == (75, 360, 288)
    assert info.fps == pytest.approx(25.0)
    with VideoReader(path, cache_size=4) as r:
        assert len(r) == 75
        order = list(range(75))
        random.Random(1).shuffle(order)
        for i in order:
            assert np.array_equal(r[i], reference[i]), f"{name} frame {i}"
    # Lossy, but close to the GRID source frame by frame (0-255 scale).
    diff = np.mean([np.abs(a.astype(int) - b).mean() for a, b in zip(reference, clip_frames, strict=True)])
    assert diff < 6.0


# -- writing -------------------------------------------------------------------


def write_turned(path: Path, frames, degrees: int) -> None:
    """A phone-style clip: each upright frame stored turned, the turn in the display matrix.

    ``degrees`` is the counter-clockwise turn a player applies (``VideoFrame.rotation``),
    so the frames are stored turned the other way.
    """
    with av.open(str(path), "w", format="mp4") as out:
        s = out.add_stream("libx264", rate=25)
        stored = [np.ascontiguousarray(np.rot90(f, -degrees // 90)) for f in frames]
        s.height, s.width = stored[0].shape[:2]
        s.pix_fmt, s.options = "yuv420p", {"crf": "12", "g": "5"}
        s.set_display_rotation(degrees)
        for f in stored:
            for p in s.encode(av.VideoFrame.from_ndarray(f, format="rgb24")):
                out.mux(p)
        for p in s.encode(None):
            out.mux(p)


@pytest.mark.parametrize("degrees", [-90, 90, 180])
def test_a_clip_stored_turned_is_read_upright_as_players_show_it(tmp_path, clip_frames, degrees):
    # Phones record portrait clips as landscape frames plus a display matrix; a reader that
    # ignored it gave sideways faces (no detection, other tools' landmarks a quarter turn off).
    path = tmp_path / f"turned{degrees}.mp4"
    upright = clip_frames[:12]
    write_turned(path, upright, degrees)
    with av.open(str(path)) as c:
        first = next(c.decode(video=0))
        assert first.rotation % 360 == degrees % 360  # the file really carries the turn
        stored_shape = first.to_ndarray(format="rgb24").shape
    info = probe(path)
    assert (info.height, info.width) == upright[0].shape[:2] == (288, 360)
    with VideoReader(path) as r:
        # Random access and a stream agree, every frame upright (within x264's loss at crf 12).
        for i in (0, 7, 3, 11):
            got = r[i]
            assert got.shape == upright[i].shape and got.flags.c_contiguous
            assert np.abs(got.astype(int) - upright[i]).mean() < 2.5
        for got, want in zip(r.iter_frames(), upright, strict=True):
            assert np.abs(got.astype(int) - want).mean() < 2.5
    if degrees % 180:
        assert stored_shape[:2] == (360, 288)  # the raw frames are the other way round


def test_writer_round_trip_with_audio(tmp_path, clip_frames):
    out = tmp_path / "sub" / "out.mp4"
    with VideoWriter(out, 25, (360, 288), audio_from=CLIP) as w:
        for f in clip_frames:
            w.write(f)
        assert not out.exists()  # only the temporary file exists while writing
    assert sorted(p.name for p in out.parent.iterdir()) == ["out.mp4"]

    info = probe(out)
    assert (info.n_frames, info.fps, info.width, info.height) == (75, 25.0, 360, 288)
    assert info.codec == "h264" and info.has_audio and info.audio_codec == "aac"
    with av.open(str(out)) as c:
        a = c.streams.audio[0]
        assert a.codec_context.name == "aac"
        assert abs(float(a.duration * a.time_base) - 3.0) < 0.1
        assert c.streams.video[0].codec_context.pix_fmt == "yuv420p"
        samples = np.concatenate([f.to_ndarray()[0] for f in c.decode(a)])
    with VideoReader(out) as r:
        assert len(r) == 75
        diff = [np.abs(r[i].astype(int) - clip_frames[i]).mean() for i in range(75)]
    assert max(diff) < 4.0

    # In sync: the copied audio correlates with the source at zero lag.
    with av.open(str(CLIP)) as c:
        source = np.concatenate([f.to_ndarray()[0] for f in c.decode(audio=0)]) / 32768.0
    n = min(len(source), len(samples)) - 4096
    r0 = np.corrcoef(source[:n], samples[:n])[0, 1]
    r_shift = np.corrcoef(source[:n], samples[1024 : n + 1024])[0, 1]
    assert r0 > 0.95 and r_shift < 0.5


#: A phone's variable frame rate: the demo clip with frames 30-32 dropped while the sound
#: runs on (a 160 ms gap), each kept frame at its own time.
VFR_KEPT = np.array([i for i in range(75) if not 30 <= i <= 32])


def write_vfr(path, clip_frames, audio=True):
    with VideoWriter(path, 25, (360, 288), audio_from=CLIP if audio else None, times=VFR_KEPT / 25) as w:
        for i in VFR_KEPT:
            w.write(clip_frames[i])
    return path


def test_a_variable_rate_clip_is_written_and_read_at_its_own_times(tmp_path, clip_frames):
    out = write_vfr(tmp_path / "vfr.mp4", clip_frames)
    with VideoReader(out) as r:
        assert len(r) == 72
        np.testing.assert_allclose(r.frame_times(), VFR_KEPT / 25, atol=1e-4)
        np.testing.assert_allclose(variable_frame_times(r), VFR_KEPT / 25, atol=1e-4)
    with VideoReader(CLIP) as r:  # a constant rate: its times are i / fps, written as they were
        np.testing.assert_allclose(r.frame_times(), np.arange(75) / 25, atol=1e-6)
        assert variable_frame_times(r) is None
    # Every frame shows at the time the source showed it, so the picture stays on the
    # sound: frame 40 of the file is source frame 43 at 1.72 s (at a constant 25 frames/s
    # it would have come at 1.60 s, 3 frames early, and the audio would end 0.12 s late).
    with av.open(str(out)) as c:
        v = c.streams.video[0]
        frames = [(float(f.time), f.to_ndarray(format="rgb24")) for f in c.decode(v)]
        a = c.streams.audio[0]
        audio_s = float(a.duration * a.time_base)
    for (t, img), i in zip(frames, VFR_KEPT, strict=True):
        assert abs(t - i / 25) < 1e-3
        assert np.abs(img.astype(int) - clip_frames[i]).mean() < 4.0
    assert abs(audio_s - 3.0) < 0.05


def test_an_anamorphic_clip_declares_its_pixels_shape(tmp_path, clip_frames):
    # HDV and AVCHD store 16:9 pictures in 1440x1080 (pixels 4:3 wide): a file written for
    # such a scene says so, or players show it squeezed. Square pixels declare nothing.
    from fractions import Fraction

    wide, square = tmp_path / "wide.mp4", tmp_path / "square.mp4"
    for out, sar in ((wide, Fraction(4, 3)), (square, None)):
        with VideoWriter(out, 25, (360, 288), sample_aspect_ratio=sar) as w:
            for f in clip_frames[:5]:
                w.write(f)
    assert sample_aspect_ratio(wide) == Fraction(4, 3)
    with av.open(str(wide)) as c:
        assert c.streams.video[0].display_aspect_ratio == Fraction(360 * 4, 288 * 3)
    assert sample_aspect_ratio(square) == 1 and sample_aspect_ratio(CLIP) == 1
    assert sample_aspect_ratio(tmp_path / "missing.mp4") == 1


def test_writer_refuses_times_that_do_not_increase(tmp_path):
    for times in ([0.0, 0.04, 0.04], [0.1, np.nan], [-0.04, 0.0], []):
        with pytest.raises(ValueError, match="times must be"):
            VideoWriter(tmp_path / "bad.mp4", 25, (64, 64), times=times)
    assert not list(tmp_path.iterdir())


def test_writer_pads_or_trims_audio_to_the_video(tmp_path, clip_frames):
    # 1 s of video from a 3 s clip: audio trimmed; 100 frames (4 s): padded.
    for n in (25, 100):
        out = tmp_path / f"n{n}.mp4"
        with VideoWriter(out, 25, (360, 288), audio_from=CLIP) as w:
            for i in range(n):
                w.write(clip_frames[i % 75])
        with av.open(str(out)) as c:
            a = c.streams.audio[0]
            assert abs(float(a.duration * a.time_base) - n / 25) < 0.1
        assert probe(out).n_frames == n


def test_writer_without_audio_and_odd_size(tmp_path, clip_frames):
    out = tmp_path / "odd.mp4"
    crop = [f[:287, :359] for f in clip_frames[:10]]
    with VideoWriter(out, 12.5, (359, 287)) as w:
        assert w.encoded_size == (360, 288)
        for f in crop:
            w.write(f)
    info = probe(out)
    assert (info.n_frames, info.width, info.height, info.has_audio) == (10, 360, 288, False)
    assert info.fps == pytest.approx(12.5)
    with VideoReader(out) as r:
        assert np.abs(r[3][:287, :359].astype(int) - crop[3]).mean() < 4.0


def test_writer_exception_leaves_no_file(tmp_path, clip_frames):
    out = tmp_path / "broken.mp4"
    with pytest.raises(RuntimeError):
        with VideoWriter(out, 25, (360, 288), audio_from=CLIP) as w:
            for f in clip_frames[:10]:
                w.write(f)
            raise RuntimeError("crash while writing")
    assert list(tmp_path.iterdir()) == []


def test_writer_rejects_bad_input(tmp_path, clip_frames):
    with pytest.raises(VideoError, match="missing.mpg"):
        VideoWriter(tmp_path / "a.mp4", 25, (360, 288), audio_from=tmp_path / "missing.mpg")
    with pytest.raises(VideoError, match=r"\.mp4"):
        VideoWriter(tmp_path / "a.avi", 25, (360, 288))
    with VideoWriter(tmp_path / "b.mp4", 25, (360, 288)) as w:
        with pytest.raises(ValueError):
            w.write(clip_frames[0][:100])
        with pytest.raises(ValueError):
            w.write(clip_frames[0].astype(np.float32))
        w.write(clip_frames[0])
    assert sorted(p.name for p in tmp_path.iterdir()) == ["b.mp4"]


# -- bad files -------------------------------------------------------------------


def test_truncated_clip_is_a_video_error(tmp_path):
    data = CLIP.read_bytes()
    for frac in (0.1, 0.5, 0.9):
        bad = tmp_path / f"cut{int(frac * 100)}.mpg"
        bad.write_bytes(data[: int(len(data) * frac)])
        with pytest.raises(VideoError, match="truncated") as e:
            probe(bad)
        assert str(bad) in str(e.value) and "\n" not in str(e.value)
        with pytest.raises(VideoError):
            VideoReader(bad)


def test_reader_without_tail_check_reads_alike_and_still_fails_on_a_cut_file(tmp_path, transcoded):
    """check_tail=False (a project clip about to be read through): same frames, same
    count; a truncated file still fails with a VideoError, at the latest when its end is read."""
    path = transcoded["h264.mp4"]
    with VideoReader(path) as a, VideoReader(path, check_tail=False) as b:
        assert len(a) == len(b) and a.info == b.info
        for fa, fb in zip(a.iter_frames(), b.iter_frames(), strict=True):
            np.testing.assert_array_equal(fa, fb)
    data = CLIP.read_bytes()
    for frac in (0.5, 0.9):
        bad = tmp_path / f"cut{int(frac * 100)}.mpg"
        bad.write_bytes(data[: int(len(data) * frac)])
        with pytest.raises(VideoError, match=bad.name):
            with VideoReader(bad, check_tail=False) as r:
                for _ in r.iter_frames():
                    pass


def test_truncated_mp4_is_a_video_error(tmp_path, transcoded):
    data = transcoded["h264.mp4"].read_bytes()
    bad = tmp_path / "cut.mp4"
    bad.write_bytes(data[: len(data) // 2])
    with pytest.raises(VideoError, match="cut.mp4"):
        probe(bad)


@pytest.mark.parametrize(
    "make, expected",
    [
        (lambda p: p.write_text("this is not a video\n" * 50), "not a readable video"),
        (lambda p: p.write_bytes(b""), "empty"),
        (lambda p: None, "no such file"),
        (lambda p: p.mkdir(), "folder"),
        (lambda p: p.write_bytes(repo_data.fixture("dlib", "2008_002470.jpg").read_bytes()), "still image"),
    ],
    ids=["text", "empty", "missing", "folder", "jpeg"],
)
def test_bad_files_are_video_errors(tmp_path, make, expected):
    path = tmp_path / "clip.mp4"
    make(path)
    for call in (probe, VideoReader):
        with pytest.raises(VideoError, match=expected) as e:
            call(path)
        assert str(path) in str(e.value) and "\n" not in str(e.value)


def test_audio_only_file_is_a_video_error(tmp_path):
    path = tmp_path / "sound.m4a"
    with av.open(str(path), "w", format="mp4") as out:
        s = out.add_stream("aac", rate=44100, layout="mono")
        f = av.AudioFrame.from_ndarray(np.zeros((1, 1024), np.float32), format="fltp", layout="mono")
        f.sample_rate, f.pts = 44100, 0
        for p in list(s.encode(f)) + list(s.encode(None)):
            out.mux(p)
    with pytest.raises(VideoError, match="no video stream"):
        probe(path)


def test_writer_resamples_and_aligns_audio(tmp_path):
    # A source whose audio AAC cannot take as is (50 kHz mono PCM with an
    # unordered layout) and which starts 0.5 s after its first video frame.
    from fractions import Fraction

    src = tmp_path / "tone.mkv"
    with av.open(str(src), "w") as out:
        v = out.add_stream("mpeg4", rate=25)
        v.width, v.height, v.pix_fmt = 64, 48, "yuv420p"
        a = out.add_stream("pcm_s16le", rate=50000, layout="mono")
        for k in range(50):
            f = av.VideoFrame.from_ndarray(np.full((48, 64, 3), 5 * k, np.uint8), format="rgb24")
            f.pts, f.time_base = k, Fraction(1, 25)
            for p in v.encode(f):
                out.mux(p)
        tone = (0.5 * np.sin(2 * np.pi * 440 * np.arange(100000) / 50000) * 32767).astype(np.int16)
        for j in range(0, 100000, 1000):
            f = av.AudioFrame.from_ndarray(tone[None, j : j + 1000], format="s16", layout="mono")
            f.sample_rate, f.pts, f.time_base = 50000, 25000 + j, Fraction(1, 50000)
            for p in a.encode(f):
                out.mux(p)
        for p in list(v.encode(None)) + list(a.encode(None)):
            out.mux(p)

    dst = tmp_path / "out.mp4"
    with VideoWriter(dst, 25, (64, 48), audio_from=src) as w:
        for _ in range(75):
            w.write(np.full((48, 64, 3), 100, np.uint8))
    with av.open(str(dst)) as c:
        s = c.streams.audio[0]
        assert (s.codec_context.name, s.rate, s.channels) == ("aac", 48000, 1)
        assert abs(float(s.duration * s.time_base) - 3.0) < 0.1
        y = np.concatenate([f.to_ndarray()[0] for f in c.decode(s)])
    level = [np.abs(y[int(t * 48000) : int((t + 0.1) * 48000)]).mean() for t in np.arange(0, 3, 0.1)]
    # Silence, then the tone (mean |0.5 sin| = 0.318) from 0.5 s to 2.5 s, then padding.
    assert max(level[:4]) < 0.02 and max(level[26:]) < 0.02
    assert all(abs(x - 0.318) < 0.03 for x in level[6:24])
