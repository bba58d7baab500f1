"""Video input and output: probing, frame-accurate random access, H.264 writing.

Frames are ``numpy.uint8`` arrays of shape ``(H, W, 3)``, RGB.

Reading (:func:`probe`, :class:`VideoReader`) is built on PyAV (FFmpeg).  A clip
is indexed once by demuxing its video packets, which reads the file but
decodes nothing: the sorted packet timestamps give the frame-index <-> pts
table and the key frames.  ``reader[i]`` then seeks to the key frame at or
before frame ``i`` and decodes forward; reading forward never seeks again.
Files whose timestamps cannot be trusted (missing or repeated) fall back to
counting frames from the start of the file: slower, but still exact.

Writing (:class:`VideoWriter`) produces H.264 (libx264, yuv420p) in ``.mp4``,
optionally with the audio of a source clip re-encoded to AAC, trimmed or padded
to the video's length.  The file appears under its final name only when it is
complete.

Every problem with a file a user supplied raises
:class:`aamcore.errors.VideoError`, one line naming the file.
"""

from __future__ import annotations

import bisect
import operator
import os
import tempfile
import threading
from collections import OrderedDict
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path
from typing import Any

import av
import cv2
import numpy as np

from aamcore.errors import VideoError

__all__ = ["ClipInfo", "probe", "VideoReader", "VideoWriter", "sample_aspect_ratio", "variable_frame_times"]

# FFmpeg prints its own notes (e.g. "ac-tex damaged" on a truncated MPEG-1
# file) straight to stderr.  They would garble the CLI's one-line error, and
# every problem they describe reaches the user as a VideoError instead.
av.logging.set_libav_level(av.logging.FATAL)

#: Most bytes of decoded frames a :class:`VideoReader` keeps by default.  A GRID frame is
#: 0.3 MB, a 1080p one 6.2 MB and a 4K one 25 MB: 64 frames of 4K would be 1.6 GB.
CACHE_BYTES = 256 * 2**20

#: Frames of at least this many bytes (RGB; beyond 2560x1440, e.g. 4K: 25 MB) are allocated
#: with their own memory maps, returned to the system when freed (:func:`_large_frames_mapped`).
LARGE_FRAME_BYTES = 16 * 2**20


def _large_frames_mapped() -> bool:
    """Have glibc serve allocations of :data:`LARGE_FRAME_BYTES` or more with ``mmap``.

    Why: glibc raises its mmap threshold to the size of the last large block freed (up to
    32 MB), after which 4K frames (25 MB) come from the heap, which fragments and is not
    given back: tracking a 250-frame 4K clip peaked at 3.9-5.1 GB of resident memory,
    with the threshold fixed at 16 MB at 0.78 GB (and 25-35 % more time, the page
    faults of fresh maps; docs/FITTING.md "Any footage").  A fixed threshold also keeps
    smaller blocks on the heap as before.  Once per process; a no-op off glibc.
    """
    global _MAPPED
    if _MAPPED is None:
        _MAPPED = False
        try:
            import ctypes

            libc = ctypes.CDLL(None)
            M_MMAP_THRESHOLD = -3  # glibc's malloc.h
            _MAPPED = bool(libc.mallopt(M_MMAP_THRESHOLD, LARGE_FRAME_BYTES))
        except (OSError, AttributeError):  # not glibc: its allocator decides
            pass
    return _MAPPED


_MAPPED: bool | None = None

# Sample rates the FFmpeg AAC encoder accepts; anything else is resampled.
_AAC_RATES = (96000, 88200, 64000, 48000, 44100, 32000, 24000, 22050, 16000, 12000, 11025, 8000)

# How many key frames further back to retry when a seek lands after its
# target, before decoding from the start of the file instead.
_SEEK_RETRIES = 2


@dataclass(frozen=True)
class ClipInfo:
    """What :func:`probe` learns about a clip.

    Attributes
    ----------
    n_frames : int
        Number of frames a full decode yields.
    fps : float
        Frame rate (frames per second).
    width, height : int
        Frame size in pixels.
    has_audio : bool
        Whether the file holds an audio stream.
    duration : float
        Length of the video in seconds, ``n_frames / fps``.
    codec : str
        FFmpeg name of the video codec (e.g. ``"mpeg1video"``, ``"h264"``).
    audio_codec : str or None
        FFmpeg name of the audio codec, None without audio.
    audio_rate : int or None
        Audio sample rate in Hz, None without audio.
    audio_channels : int or None
        Number of audio channels, None without audio.
    """

    n_frames: int
    fps: float
    width: int
    height: int
    has_audio: bool
    duration: float
    codec: str
    audio_codec: str | None = None
    audio_rate: int | None = None
    audio_channels: int | None = None


# ----------------------------------------------------------------------------
# Opening
# ----------------------------------------------------------------------------


def _open_input(path: Path):
    """Open ``path`` with PyAV and return (container, video stream)."""
    if not path.exists():
        raise VideoError(path, "no such file")
    if path.is_dir():
        raise VideoError(path, "is a folder, not a video file")
    if path.stat().st_size == 0:
        raise VideoError(path, "is empty (0 bytes)")
    try:
        container = av.open(str(path), mode="r")
    except av.error.FFmpegError as e:
        raise VideoError(path, f"not a readable video file ({_reason(e)})") from None
    except OSError as e:
        raise VideoError(path, f"cannot be opened ({e.strerror or e})") from None
    try:
        fmt = container.format.name
        # FFmpeg opens a lone picture as a one-frame "video"; for this tool a
        # still is not a clip, and a clear message beats a 1-frame clip.
        if fmt == "image2" or fmt.endswith("_pipe"):
            raise VideoError(path, f"is a still image ({fmt}), not a video")
        if not container.streams.video:
            raise VideoError(path, "has no video stream")
        stream = container.streams.video[0]
        if stream.codec_context is None or not stream.codec_context.name:
            raise VideoError(path, "its video codec is not supported")
    except BaseException:
        container.close()
        raise
    return container, stream


def _reason(error: Exception) -> str:
    # PyAV's messages end with the file name, which VideoError already names.
    text = getattr(error, "strerror", None) or str(error)
    return text.split(": '")[0].strip().rstrip(":") or type(error).__name__


def _fps_of(stream, pts) -> float:
    """Frame rate: the stream's declared rate, else measured from timestamps."""
    for rate in (stream.average_rate, stream.guessed_rate, stream.base_rate):
        if rate and float(rate) > 0:
            return float(rate)
    if pts and len(pts) > 1 and stream.time_base:
        span = float((pts[-1] - pts[0]) * stream.time_base)
        if span > 0:
            return (len(pts) - 1) / span
    return 25.0  # nothing to go on: the most common rate for this corpus


def probe(path) -> ClipInfo:
    """Describe a video file without decoding all of it.

    The frame count is the number of frames a full decode yields: it comes
    from demuxing every video packet (MPEG-1 program streams such as GRID's
    carry no reliable count in their headers), and the last group of pictures
    is decoded to check that the file is not truncated.

    Parameters
    ----------
    path : str or Path
        The video file.

    Returns
    -------
    ClipInfo

    Raises
    ------
    VideoError
        The file is missing, empty, not a video, truncated or corrupt.
    """
    with VideoReader(path, cache_size=0) as reader:
        return reader.info


def sample_aspect_ratio(path) -> Fraction:
    """The shape of a clip's pixels (a pixel's width over its height) as its file declares it.

    1 for square pixels, or when the file says nothing or cannot be opened (reading it
    properly raises elsewhere). Anamorphic footage stores wider pictures in fewer
    columns: DV at 720x576 (16:15 or 64:45), HDV and AVCHD at 1440x1080 (4:3). Frames
    are fitted and composited as stored; an export onto such a scene must declare the
    same shape, or players show every face squeezed. From the headers: nothing is decoded.
    """
    try:
        with av.open(str(path)) as c:
            s = c.streams.video[0]
            sar = s.sample_aspect_ratio or s.codec_context.sample_aspect_ratio
    except (av.error.FFmpegError, IndexError, OSError):
        return Fraction(1)
    return Fraction(sar) if sar and sar > 0 else Fraction(1)


#: Time base of a variable-rate export (90 kHz, MPEG's clock): any frame time to 11 us.
_VFR_TIME_BASE = Fraction(1, 90000)

#: Frame periods a frame's time may stray from ``i / fps`` before a clip counts as having
#: a variable frame rate (:func:`variable_frame_times`).
VFR_TOLERANCE = 0.25


def variable_frame_times(reader: VideoReader) -> np.ndarray | None:
    """The frames' times (:meth:`VideoReader.frame_times`) when they are not ``i / fps``.

    Phones record at a variable frame rate: under low light, or when the phone is busy, a
    frame comes late or is dropped, while the audio runs on. An export written at a
    constant ``fps`` then drifts from the source's audio by the time the gaps add up to;
    written at these times (:class:`VideoWriter`'s ``times``) it stays in sync. None for
    a constant-rate clip (every frame within :data:`VFR_TOLERANCE` of a period of
    ``i / fps``), whose export keeps the constant rate, or when the times are unknown.
    """
    times = reader.frame_times()
    fps = float(reader.info.fps)
    if times is None or len(times) < 2 or not fps > 0:
        return None
    stray = np.abs(times - np.arange(len(times)) / fps).max() * fps
    return times if stray > VFR_TOLERANCE else None


# ----------------------------------------------------------------------------
# Reading
# ----------------------------------------------------------------------------


class VideoReader:
    """Frame-accurate random access to a video file, with a bounded cache.

    ``reader[i]`` is identical to the ``i``-th frame of a plain sequential
    decode, whatever the order of access.  Reading forward continues the
    current decode; any other jump seeks to the key frame at or before the
    target and decodes forward from there.  Decoded frames are kept in a
    least-recently-used cache of at most ``cache_size`` frames, so memory does
    not grow with the clip's length.  Access is serialised by a lock, so a
    reader may be shared between threads.

    Parameters
    ----------
    path : str or Path
        The video file.
    cache_size : int
        Most decoded frames to keep (0 disables the cache).
    cache_bytes : int
        Most bytes of decoded frames to keep (:data:`CACHE_BYTES` by default): large
        frames are kept fewer, but always at least one.
    check_tail : bool
        Decode the last group of pictures on opening, to fail at once on a truncated
        file (default).  False for a file already probed (a project's clip, whose
        checksum is recorded) that is about to be read through: the count comes
        from the packet table, and a damaged frame in the last group of pictures
        still raises when it is decoded.

    Raises
    ------
    VideoError
        The file is missing, empty, not a video, truncated or corrupt.

    Examples
    --------
    >>> with VideoReader("clip.mpg") as r:                # doctest: +SKIP
    ...     first, last = r[0], r[-1]
    ...     for frame in r.iter_frames(10, 20):
    ...         pass
    """

    def __init__(self, path, cache_size: int = 64, check_tail: bool = True, cache_bytes: int = CACHE_BYTES):
        if int(cache_size) < 0:
            raise ValueError(f"cache_size must be >= 0, got {cache_size}")
        if int(cache_bytes) < 0:
            raise ValueError(f"cache_bytes must be >= 0, got {cache_bytes}")
        self.path = Path(path)
        self.cache_size = int(cache_size)
        self.cache_bytes = int(cache_bytes)
        self._cache: OrderedDict[int, np.ndarray] = OrderedDict()
        self._lock = threading.RLock()
        # PyAV objects and the decoder's state; the frame table (_pts, _index_of) is
        # None once timestamps proved unusable (frames are then counted).
        self._container: Any = None
        self._stream: Any = None
        self._frames: Any = None  # the live decode generator
        self._lookahead: Any = None  # a frame taken from it but not yet used
        self._pos: int | None = None  # index of the next frame the generator gives
        self._pts: Any = None  # presentation time of each frame, in order
        self._index_of: Any = None  # presentation time -> frame index
        self._trusted = False  # frames from the generator equal a sequential decode
        self._fresh = False  # the generator started at the file's start
        self._counter = 0  # frames given since the file was opened (counting mode)
        self._strict_from: int | None = None  # raise for damaged frames from this index on
        self._seek_by = "pts"  # how seeks land on key frames (learnt per file)
        self._closed = False
        self.seeks = 0  # seeks made so far (for tests and benchmarks)
        self._turns = 0  # quarter turns from the display matrix (_display_turns)
        try:
            self._index()
            if check_tail:
                self._check_tail()
            elif self._pts is not None:
                self._strict_from = self._keyframes[-1]
            else:
                self._count_all()  # no usable timestamps: counting is the only way
        except BaseException:
            self.close()
            raise

    # -- public API ---------------------------------------------------------

    def __len__(self) -> int:
        return self.info.n_frames

    def frame_times(self) -> np.ndarray | None:
        """Each frame's presentation time, in seconds from the first frame's.

        From the file's timestamps (read when the clip was opened: nothing is decoded).
        None for a file whose timestamps are missing or repeated (its frames are counted,
        and only ``i / fps`` is known).
        """
        with self._lock:
            if self._pts is None or not self._time_base:
                return None
            pts = np.asarray(self._pts, dtype=np.float64)
            return (pts - pts[0]) * float(self._time_base)

    def __getitem__(self, index) -> np.ndarray:
        """Frame ``index`` (negative counts from the end) as (H, W, 3) uint8 RGB.

        The array is the caller's own copy: drawing on it leaves the cache intact.
        """
        i = self._normalise(index)
        with self._lock:
            frame = self._get(i, keep=True)
            # A copy only of a frame the cache shares (an HD frame is 6-25 MB to copy).
            return frame.copy() if self._cache.get(i) is frame else frame

    def iter_frames(self, start: int = 0, stop: int | None = None):
        """Yield frames ``start`` .. ``stop - 1`` in order, decoding sequentially.

        Frames pass through without filling the cache (a long clip would only
        evict the frames a user is scrubbing around).

        Parameters
        ----------
        start : int
            First frame (negative counts from the end).
        stop : int, optional
            One past the last frame; default the end of the clip.

        Yields
        ------
        numpy.ndarray
            (H, W, 3) uint8 RGB frames.
        """
        start, stop, _ = slice(start, stop).indices(len(self))
        for i in range(start, stop):
            with self._lock:
                frame = self._get(i, keep=False)
                if self._cache.get(i) is frame:  # the cache's own: the caller gets a copy
                    frame = frame.copy()
            yield frame

    def __iter__(self):
        return self.iter_frames()

    def peek(self, index) -> np.ndarray | None:
        """Frame ``index`` if it is in the cache (read-only, shared), else None: never decodes."""
        i = self._normalise(index)
        with self._lock:
            return self._cache.get(i)

    def keep(self, index, frame: np.ndarray) -> None:
        """Put a frame decoded elsewhere (e.g. by a sequential pass) into the cache."""
        i = self._normalise(index)
        frame = np.array(frame, dtype=np.uint8)
        frame.setflags(write=False)
        with self._lock:
            self._remember(i, frame)

    @property
    def cached_indices(self) -> list[int]:
        """Indices of the frames now in the cache, least recently used first."""
        with self._lock:
            return list(self._cache)

    def close(self) -> None:
        """Release the file.  Safe to call twice."""
        with self._lock:
            self._drop_decoder()
            self._cache.clear()
            self._closed = True

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False

    def __repr__(self) -> str:
        i = self.info
        return (f"VideoReader({str(self.path)!r}, {i.n_frames} frames, "
                f"{i.width}x{i.height} @ {i.fps:g} fps)")

    # -- indexing -----------------------------------------------------------

    def _index(self) -> None:
        """Build the frame table by demuxing (no decoding)."""
        self._ensure_open()
        stamps, packets = [], []
        try:
            for packet in self._container.demux(self._stream):
                if packet.size == 0:  # the end-of-stream flush packet
                    continue
                ts = packet.pts if packet.pts is not None else packet.dts
                stamps.append(ts)
                packets.append((ts, packet.dts, packet.pos, packet.is_keyframe))
        except av.error.FFmpegError as e:
            raise VideoError(self.path, f"corrupt video data ({_reason(e)})") from None
        if not stamps:
            raise VideoError(self.path, "contains no video frames")
        self._drop_decoder()

        # Packets come in decode order; sorted presentation times number the
        # frames as a decoder gives them.  Missing or repeated timestamps make
        # that impossible: such files are read by counting frames instead.
        if None in stamps or len(set(stamps)) != len(stamps):
            self._pts = self._index_of = None
            self._keyframes, self._key_dts, self._key_pos = [], [], []
            self._keyset = set()
        else:
            self._pts = sorted(stamps)
            self._index_of = {p: i for i, p in enumerate(self._pts)}
            keys = sorted((self._index_of[ts], dts, pos) for ts, dts, pos, key in packets if key)
            if not keys or keys[0][0] != 0:
                keys.insert(0, (0, None, None))  # frame 0 is always reachable
            self._keyframes = [k for k, _, _ in keys]
            self._keyset = set(self._keyframes)
            self._key_dts = [dts for _, dts, _ in keys]
            self._key_pos = [pos if pos is not None and pos >= 0 else None for _, _, pos in keys]

        self._ensure_open()
        stream = self._stream
        audio = self._container.streams.audio[0] if self._container.streams.audio else None
        self._width, self._height = int(stream.codec_context.width), int(stream.codec_context.height)
        if self._width <= 0 or self._height <= 0:
            raise VideoError(self.path, "its video stream has no frame size")
        self._fps = _fps_of(stream, self._pts)
        self._time_base = stream.time_base
        self._codec = stream.codec_context.name
        self._audio = None if audio is None else (
            audio.codec_context.name, int(audio.codec_context.sample_rate), int(audio.codec_context.channels))
        self._turns = self._display_turns()  # last: it reopens the container
        if self._turns % 2:
            self._width, self._height = self._height, self._width
        self._set_info(len(stamps))
        if 3 * self._width * self._height >= LARGE_FRAME_BYTES:
            _large_frames_mapped()

    def _display_turns(self) -> int:
        """Quarter turns (counter-clockwise, ``np.rot90``'s ``k``) that show the frames as a
        player does.

        Phones store a portrait clip as landscape frames and record the turn in the
        container's display matrix; FFmpeg's and OpenCV's readers apply it (so do the tools
        that write landmark files), PyAV hands over the frames as stored.  Without this a
        phone's portrait clip came out sideways: no face found, and landmarks from other
        tools a quarter turn off.  PyAV shows the matrix on decoded frames only
        (``VideoFrame.rotation``, counter-clockwise degrees), so frame 0 is decoded here and
        kept as the decode's next frame.  Odd angles are rounded to a quarter turn.
        """
        self._reopen()
        frame = self._next_frame(0)
        self._lookahead = frame  # the decode goes on from frame 0: nothing is decoded twice
        rotation = float(getattr(frame, "rotation", 0) or 0) if frame is not None else 0.0
        return int(round(rotation / 90.0)) % 4

    def _upright(self, frame) -> np.ndarray:
        """A decoded frame as (H, W, 3) uint8 RGB, turned as the display matrix says."""
        rgb = frame.to_ndarray(format="rgb24")
        return np.ascontiguousarray(np.rot90(rgb, self._turns)) if self._turns else rgb

    def _set_info(self, n_frames: int) -> None:
        a = self._audio
        self.info = ClipInfo(
            n_frames=n_frames,
            fps=self._fps,
            width=self._width,
            height=self._height,
            has_audio=a is not None,
            duration=n_frames / self._fps,
            codec=self._codec,
            audio_codec=a[0] if a else None,
            audio_rate=a[1] if a else None,
            audio_channels=a[2] if a else None,
        )

    def _check_tail(self) -> None:
        """Decode the last group of pictures; count all frames if need be.

        A truncated file shows at its end: FFmpeg conceals the damage of a
        cut-off last frame (and flags it corrupt) rather than failing, and a
        lost last packet leaves a frame undecodable.
        """
        n = len(self)
        if self._pts is not None:
            self._strict_from = self._keyframes[-1]
            try:
                # One request for the last frame decodes the whole group in order, each
                # frame checked on the way (_take); only the last is converted to RGB
                # (converting each cost 6 s on opening a 250-frame 4K clip in one group).
                self._get(n - 1, keep=False)
            finally:
                self._strict_from = None
            if self._pts is not None:
                return
        self._count_all()

    def _count_all(self) -> None:
        """Frame count of a file whose timestamps cannot be trusted: decode it all."""
        self._pts = self._index_of = None
        self._reopen()
        n = 0
        while True:
            frame = self._next_frame(n)
            if frame is None:
                break
            if frame.is_corrupt:
                raise VideoError(self.path, f"frame {n} is damaged: the file is truncated or corrupt")
            n += 1
        self._drop_decoder()
        if n == 0:
            raise VideoError(self.path, "contains no decodable video frames")
        self._set_info(n)

    # -- access -------------------------------------------------------------

    def _normalise(self, index) -> int:
        try:
            i = operator.index(index)  # ints and numpy integers, not floats
        except TypeError:
            raise TypeError(f"frame index must be an integer, not {type(index).__name__}") from None
        n = len(self)
        if i < 0:
            i += n
        if not 0 <= i < n:
            raise IndexError(f"frame {index} out of range for {self.path.name} ({n} frames)")
        return i

    def _limit(self, frame_bytes: int) -> int:
        """Frames the cache holds: ``cache_size``, fewer when ``cache_bytes`` says so (>= 1)."""
        if self.cache_size == 0:
            return 0
        return max(1, min(self.cache_size, self.cache_bytes // max(int(frame_bytes), 1)))

    def _remember(self, i: int, frame: np.ndarray) -> None:
        if self.cache_size == 0:
            return
        self._cache[i] = frame
        self._cache.move_to_end(i)
        limit = self._limit(frame.nbytes)
        while len(self._cache) > limit:
            self._cache.popitem(last=False)

    def _get(self, i: int, keep: bool) -> np.ndarray:
        if self._closed:
            raise ValueError(f"{self.path}: the reader is closed")
        if i in self._cache:
            self._cache.move_to_end(i)
            return self._cache[i]
        if self._pts is None:
            return self._get_counting(i, keep)
        return self._get_seeking(i, keep)

    def _get_seeking(self, i: int, keep: bool) -> np.ndarray:
        k = bisect.bisect_right(self._keyframes, i) - 1  # last key frame <= i
        # Continue the live decode when no key frame lies between it and i:
        # a seek could not start any closer.
        if self._frames is not None and self._pos is not None and self._keyframes[k] <= self._pos <= i:
            found = self._decode_until(i, keep)
            if found is not None:
                return found
            if self._pts is None:  # switched to counting mode
                return self._get_counting(i, keep)
        # Seek plans, best first: the key frame by the way that worked last,
        # then the other ways, then earlier key frames, then the file's start.
        # The first GOP is simply decoded from the start: always exact, and
        # MPEG-PS seeks to time 0 land a GOP late.
        ways = [self._seek_by] + [w for w in ("pts", "dts", "bytes") if w != self._seek_by]
        plans = [(k, w) for w in ways] + [(k - j, self._seek_by) for j in range(1, _SEEK_RETRIES + 1) if k > j]
        if k == 0:
            plans = []
        for key, way in plans:
            if self._seek(key, way):
                found = self._decode_until(i, keep)
                if found is not None:
                    if key == k:
                        self._seek_by = way
                    return found
                if self._pts is None:  # switched to counting mode
                    return self._get_counting(i, keep)
        self._reopen()
        found = self._decode_until(i, keep)
        if found is not None:
            return found
        if self._pts is None:
            return self._get_counting(i, keep)
        raise VideoError(self.path, f"frame {i} cannot be decoded: the file is truncated or corrupt")

    def _decode_until(self, i: int, keep: bool):
        """Decode forward to frame i; None when it cannot be reached from here."""
        pending: Any = None  # (index, frame) of a key frame whose timestamp awaits confirmation
        while True:
            frame = self._next_frame(i)
            idx = None if frame is None else self._index_of.get(frame.pts)
            if not self._trusted:
                # After a seek, only a key frame and what follows it decode as
                # in a sequential decode.  Decoders may also mislabel the first
                # frame after a flush (MPEG-2 with B-frames gives its I-frame a
                # later frame's pts), so a key frame counts only when it is one
                # in the packet table and the next frame follows it.
                confirmed = pending is not None and (
                    idx == pending[0] + 1 or (frame is None and pending[0] == len(self) - 1))
                if not confirmed:
                    if frame is None or (idx is not None and idx > i):
                        return None  # the end, or landed after the target
                    ok = frame.key_frame and idx is not None and idx in self._keyset and idx <= i
                    pending = (idx, frame) if ok else None
                    continue
                self._trusted = True
                self._pos = pending[0]
                got = self._take(pending[0], pending[1], i, keep)
                if got is not None:
                    self._lookahead = frame  # the confirming frame comes next
                    return got
            if frame is None:
                return None
            if idx is None or idx != self._pos:
                # Frames out of order or unknown: the timestamps cannot be
                # trusted.  From the file's start that holds for the whole
                # file (count frames instead); after a seek, seek otherwise.
                if self._fresh:
                    self._pts = self._index_of = None
                self._drop_decoder()
                return None
            got = self._take(idx, frame, i, keep)
            if got is not None:
                return got

    def _take(self, idx: int, frame, i: int, keep: bool):
        """Account for decoded frame idx on the way to i; its pixels if idx == i."""
        self._pos = idx + 1
        if self._strict_from is not None and idx >= self._strict_from and frame.is_corrupt:
            raise VideoError(self.path, f"frame {idx} is damaged: the file is truncated or corrupt")
        return self._keep(idx, frame, i, keep)

    def _keep(self, idx: int, frame, i: int, keep: bool):
        """Pixels of decoded frame idx if it is the target i (else None), caching as we go."""
        if idx == i:
            rgb = self._upright(frame)
            if keep:
                self._remember(i, rgb)
            return rgb
        if keep and i - idx <= self._limit(3 * frame.width * frame.height) // 2 and idx not in self._cache:
            # Keep the frames just before the target: stepping back one
            # frame then costs no new seek.
            self._remember(idx, self._upright(frame))
        return None

    def _get_counting(self, i: int, keep: bool) -> np.ndarray:
        if self._frames is None or self._counter > i:
            self._reopen()
        while True:
            frame = self._next_frame(i)
            if frame is None:
                raise VideoError(self.path, f"frame {i} cannot be decoded: the file is truncated or corrupt")
            idx = self._counter
            self._counter += 1
            rgb = self._keep(idx, frame, i, keep)
            if rgb is not None:
                return rgb

    def _next_frame(self, i: int):
        if self._lookahead is not None:
            frame, self._lookahead = self._lookahead, None
            return frame
        if self._frames is None:
            return None
        try:
            return next(self._frames)
        except StopIteration:
            self._frames = None
            self._pos = None
            return None
        except av.error.FFmpegError as e:
            self._drop_decoder()
            raise VideoError(self.path, f"cannot decode frame {i} ({_reason(e)})") from None

    def _ensure_open(self) -> None:
        if self._container is None:
            self._container, self._stream = _open_input(self.path)
            # Decoding threads speed up large frames; results are identical.
            self._stream.thread_type = "AUTO"

    def _seek(self, k: int, way: str) -> bool:
        """Seek to the k-th key frame (position in the key-frame list).

        ``way`` is what to seek to: its ``"pts"`` (exact for demuxers with an
        index: mp4, mkv, avi, flv), its ``"dts"`` (exact for MPEG program and
        transport streams, where a pts lands a GOP late) or its byte position.
        """
        self._ensure_open()
        target = {"pts": self._pts[self._keyframes[k]], "dts": self._key_dts[k], "bytes": self._key_pos[k]}[way]
        if target is None:
            return False
        try:
            if way == "bytes":
                self._container.seek(target, unsupported_byte_offset=True)
            else:
                self._container.seek(target, backward=True, any_frame=False, stream=self._stream)
        except av.error.FFmpegError:
            # Some demuxers refuse one kind of seek; start afresh next time.
            self._drop_decoder()
            return False
        self.seeks += 1
        self._frames = self._container.decode(self._stream)
        self._lookahead = None
        self._pos = None
        self._trusted = self._fresh = False
        return True

    def _reopen(self) -> None:
        """Start decoding from the very start of the file."""
        self._drop_decoder()
        self._ensure_open()
        self._frames = self._container.decode(self._stream)
        self._pos = 0
        self._trusted = self._fresh = True  # a decode from the start is the reference
        self._counter = 0

    def _drop_decoder(self) -> None:
        if self._container is not None:
            try:
                self._container.close()
            except av.error.FFmpegError:
                pass
        self._container = self._stream = self._frames = self._lookahead = None
        self._pos = None
        self._trusted = self._fresh = False


# ----------------------------------------------------------------------------
# Writing
# ----------------------------------------------------------------------------


class _AudioCopier:
    """Re-encode a source clip's audio into an output stream, in step with video.

    The source is decoded and resampled lazily, so memory stays small for long
    clips; samples are aligned to the source's first video frame, and the total
    is trimmed or padded with silence to the output video's length.
    """

    def __init__(self, source: Path, output, opened):
        """``opened``: ``(container, video stream)`` of ``source`` (:func:`_open_input`), now owned here."""
        self.source = source
        container, vstream = opened
        self._container = container
        astream = container.streams.audio[0]
        cc = astream.codec_context
        self.rate = cc.sample_rate if cc.sample_rate in _AAC_RATES else 48000
        # By channel count: files may declare an unordered layout ("1 channels")
        # that the AAC encoder refuses; more than two channels are downmixed.
        self.layout = "mono" if cc.channels == 1 else "stereo"
        self.stream = output.add_stream("aac", rate=self.rate, layout=self.layout)
        self.stream.bit_rate = 128000
        self._output = output
        self._resampler = av.AudioResampler(format="fltp", layout=self.layout, rate=self.rate)
        self._fifo = av.AudioFifo()
        self._frames = container.decode(astream)
        self._pushed = 0  # samples written into the fifo
        self._encoded = 0  # samples sent to the encoder
        self._exhausted = False
        # Where the first video frame is, in the source's own time: audio
        # before it is dropped, a late start is padded with silence.
        self._video_start = float(vstream.start_time * vstream.time_base) if vstream.start_time is not None else 0.0
        self._started = False
        self._skip = 0  # source samples still to drop (audio starting early)

    def _silence(self, n: int):
        channels = len(av.AudioLayout(self.layout).channels)
        frame = av.AudioFrame.from_ndarray(np.zeros((channels, n), np.float32), format="fltp", layout=self.layout)
        frame.sample_rate = self.rate
        return frame

    def _push(self, frame) -> None:
        frame.pts = None  # the fifo checks continuity of pts; we count samples
        self._fifo.write(frame)
        self._pushed += frame.samples

    def _pull_source(self) -> bool:
        """Move one decoded source frame into the fifo; False at the end."""
        if self._exhausted:
            return False
        try:
            frame = next(self._frames, None)
        except av.error.FFmpegError as e:
            raise VideoError(self.source, f"cannot decode its audio ({_reason(e)})") from None
        if frame is None:
            self._exhausted = True
            out = self._resampler.resample(None)
        else:
            if not self._started:
                self._started = True
                offset = (frame.time if frame.time is not None else self._video_start) - self._video_start
                if offset > 0:
                    self._push(self._silence(int(round(offset * self.rate))))
                elif offset < 0:
                    self._skip = int(round(-offset * self.rate))
            out = self._resampler.resample(frame)
        for f in out:
            self._push(f)
        if self._skip and self._fifo.samples:
            take = min(self._skip, self._fifo.samples)
            self._fifo.read(take)
            self._pushed -= take
            self._skip -= take
        return not self._exhausted or bool(out)

    def _encode(self, frame) -> None:
        for packet in self.stream.encode(frame):
            self._output.mux(packet)

    def advance(self, seconds: float | Fraction, final: bool = False) -> None:
        """Encode audio up to ``seconds`` of output (exactly that much if final)."""
        target = int(round(seconds * self.rate))
        size = self.stream.codec_context.frame_size or 1024
        while self._pushed < target + (0 if final else size):
            if not self._pull_source():
                break
        if final and self._pushed < target:
            self._push(self._silence(target - self._pushed))
        while self._encoded < target and self._fifo.samples:
            n = min(size, target - self._encoded)
            if n < size and not final:
                break
            frame = self._fifo.read(n)
            if frame is None:
                break
            frame.pts = self._encoded
            frame.time_base = Fraction(1, self.rate)
            self._encoded += frame.samples
            self._encode(frame)
        if final:
            self._encode(None)

    def close(self) -> None:
        self._container.close()


class VideoWriter:
    """Write RGB frames to an H.264 ``.mp4``, optionally with a clip's audio.

    The video is libx264 in yuv420p with a key frame every 2 s, so that it
    seeks fast.  yuv420p needs an even width and height: an
    odd size is padded by one row / column repeating the edge pixels (``size``
    is what the caller gives; ``encoded_size`` is what the file holds).  When
    ``audio_from`` names a file with an audio track, that audio is re-encoded
    to AAC, aligned to the source's first video frame, and trimmed or padded
    with silence to the written video's duration.  A file without audio gives
    a silent output.

    Frames go to a temporary file in the same folder, renamed to ``path`` by
    :meth:`close`: a crash never leaves a half-written file under the final
    name, and an exception inside a ``with`` block removes the temporary file.

    Parameters
    ----------
    path : str or Path
        Output file; must end in ``.mp4``.  Its folder is created if needed.
    fps : float or Fraction
        Frame rate.
    size : (int, int)
        Frame size as (width, height).
    audio_from : str or Path, optional
        Video whose audio track is copied in.
    crf : int
        x264 constant rate factor (0 lossless, 18 visually lossless, 51 worst).
    preset : str
        x264 speed / compression trade-off.
    times : (N,) array, optional
        Each frame's time in seconds (increasing, from 0): a variable frame rate, as the
        source's (:func:`variable_frame_times`), so that the audio stays in sync; frames
        beyond them follow at ``fps``.  Without it frame ``i`` is at ``i / fps``.
    sample_aspect_ratio : Fraction, optional
        The pixels' shape to declare (:func:`sample_aspect_ratio` of the clip the frames
        come from); square (nothing declared) by default.

    Raises
    ------
    VideoError
        ``path`` is not ``.mp4``, or ``audio_from`` cannot be read.

    Examples
    --------
    >>> with VideoWriter("out.mp4", 25, (360, 288), audio_from="clip.mpg") as w:  # doctest: +SKIP
    ...     for frame in frames:
    ...         w.write(frame)
    """

    def __init__(self, path, fps, size, audio_from=None, crf: int = 18, preset: str = "medium",
                 times=None, sample_aspect_ratio=None):
        self.path = Path(path)
        if self.path.suffix.lower() != ".mp4":
            raise VideoError(self.path, "output video must be an .mp4 file")
        try:
            width, height = (int(v) for v in size)
        except (TypeError, ValueError):
            raise ValueError(f"size must be (width, height), got {size!r}") from None
        if width <= 0 or height <= 0:
            raise ValueError(f"size must be positive, got {size!r}")
        self.fps = Fraction(fps).limit_denominator(100000)
        if self.fps <= 0:
            raise ValueError(f"fps must be positive, got {fps!r}")
        if not 0 <= int(crf) <= 51:
            raise ValueError(f"crf must be in 0..51, got {crf!r}")
        self._times = None
        if times is not None:
            t = np.asarray(times, dtype=np.float64)
            if t.ndim != 1 or not len(t) or not np.isfinite(t).all() or t[0] < 0 or (np.diff(t) <= 0).any():
                raise ValueError("times must be finite, increasing seconds from 0, one per frame")
            self._times = t
        self.size = (width, height)
        self.encoded_size = (width + width % 2, height + height % 2)
        self.audio_from = Path(audio_from) if audio_from is not None else None
        self.n_written = 0
        self._audio = None
        self._closed = False

        self.path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=self.path.parent, prefix=f".{self.path.name}.", suffix=".tmp")
        os.close(fd)
        self._tmp = Path(tmp)
        source = None
        try:
            # A bad audio source fails here, and only the temporary file (removed) ever
            # existed.  Opening it is enough to know (a full probe would also decode the
            # source's last group of pictures: 0.7 s for an HD clip, on every export),
            # and the copier reads from that opening.
            if self.audio_from is not None:
                source = _open_input(self.audio_from)
                if not source[0].streams.audio:
                    source[0].close()
                    source = None
            self._out = av.open(str(self._tmp), mode="w", format="mp4", options={"movflags": "+faststart"})
            vs = self._out.add_stream("libx264", rate=self.fps)
            if self._times is not None:
                # Frames at their own times (a variable rate): a time base fine enough for
                # any of them; x264's rate control follows the timestamps.
                vs.time_base = vs.codec_context.time_base = _VFR_TIME_BASE
            vs.width, vs.height = self.encoded_size
            vs.pix_fmt = "yuv420p"
            if sample_aspect_ratio is not None and Fraction(sample_aspect_ratio) != 1:
                vs.codec_context.sample_aspect_ratio = Fraction(sample_aspect_ratio)
            # A key frame every 2 s keeps seeking in the output fast (the GUI
            # scrubs exports too) at little cost in size.
            gop = max(1, round(2 * float(self.fps)))
            # mbtree off: with it, the bundled x264 encodes identical frames differently
            # from one process to the next (also with one thread; seen on side-by-side
            # exports of the demo), and exports must be reproducible.  Costs size at a
            # given crf, not quality.
            vs.options = {"crf": str(int(crf)), "preset": preset, "g": str(gop), "x264-params": "mbtree=0"}
            # Frames are converted with the BT.601 matrix; say so in the file
            # so players do not assume BT.709 for HD sizes.
            vs.codec_context.colorspace = av.video.reformatter.Colorspace.ITU601
            vs.codec_context.color_range = av.video.reformatter.ColorRange.MPEG
            self._vstream = vs
            if source is not None and self.audio_from is not None:
                self._audio = _AudioCopier(self.audio_from, self._out, source)
        except BaseException:
            if source is not None and self._audio is None:
                source[0].close()
            self._abort()
            raise

    def write(self, frame) -> None:
        """Append one frame: (height, width, 3) uint8 RGB, the writer's ``size``."""
        if self._closed:
            raise ValueError(f"{self.path}: the writer is closed")
        frame = np.asarray(frame)
        w, h = self.size
        if frame.shape != (h, w, 3) or frame.dtype != np.uint8:
            raise ValueError(f"frame must be ({h}, {w}, 3) uint8 RGB, got {frame.shape} {frame.dtype}")
        if self.encoded_size != self.size:
            ew, eh = self.encoded_size
            frame = np.pad(frame, ((0, eh - h), (0, ew - w), (0, 0)), mode="edge")
        # RGB -> YUV 4:2:0 by OpenCV: the same BT.601 limited-range matrix as FFmpeg's
        # swscale (within 1-2 levels), 25x faster (0.5 vs 12.5 ms at 1280x720, where it
        # was a third of an HD export).  The encoded size is even, as 4:2:0 needs.
        yuv = np.ascontiguousarray(cv2.cvtColor(np.ascontiguousarray(frame), cv2.COLOR_RGB2YUV_I420), dtype=np.uint8)
        vf = av.VideoFrame.from_ndarray(yuv, format="yuv420p")
        if self._times is None:
            vf.pts = self.n_written
            vf.time_base = 1 / self.fps
        else:
            vf.pts = int(round(self._start(self.n_written) / _VFR_TIME_BASE))
            vf.time_base = _VFR_TIME_BASE
        try:
            for packet in self._vstream.encode(vf):
                self._out.mux(packet)
            self.n_written += 1
            if self._audio is not None:
                self._audio.advance(self._start(self.n_written))
        except av.error.FFmpegError as e:
            self._abort()
            raise VideoError(self.path, f"cannot write video ({_reason(e)})") from e

    def _start(self, k: int) -> float | Fraction:
        """When frame ``k`` starts (seconds): ``k / fps``, or its time in ``times`` (a frame
        past them follows the last at the nominal rate)."""
        t = self._times
        if t is None:
            return k / self.fps
        if k < len(t):
            return float(t[k])
        return float(t[-1] + (k - len(t) + 1) / self.fps)

    @property
    def duration(self) -> float:
        """Seconds of video written so far."""
        return float(self._start(self.n_written))

    def close(self) -> None:
        """Finish the file and move it to its final name.  Safe to call twice."""
        if self._closed:
            return
        if self.n_written == 0:
            self._abort()
            raise ValueError(f"{self.path}: no frames were written")
        try:
            for packet in self._vstream.encode(None):
                self._out.mux(packet)
            if self._audio is not None:
                self._audio.advance(self._start(self.n_written), final=True)
                self._audio.close()
            self._out.close()
            with open(self._tmp, "rb+") as f:
                os.fsync(f.fileno())
            # mkstemp makes the file private (0600); give it the usual mode.
            umask = os.umask(0)
            os.umask(umask)
            os.chmod(self._tmp, 0o666 & ~umask)
            os.replace(self._tmp, self.path)
        except av.error.FFmpegError as e:
            self._abort()
            raise VideoError(self.path, f"cannot write video ({_reason(e)})") from e
        except BaseException:
            self._abort()
            raise
        self._closed = True

    def _abort(self) -> None:
        """Drop the temporary file; the final name is never touched."""
        self._closed = True
        for closer in (getattr(self, "_audio", None), getattr(self, "_out", None)):
            if closer is not None:
                try:
                    closer.close()
                except Exception:
                    pass
        try:
            self._tmp.unlink()
        except (OSError, AttributeError):
            pass

    def __enter__(self):
        return self

    def __exit__(self, exc_type, exc, tb):
        if exc_type is None:
            self.close()
        else:
            self._abort()
        return False

    def __del__(self):
        # Garbage-collected without close(): never leave the temp file behind.
        if not getattr(self, "_closed", True):
            self._abort()
