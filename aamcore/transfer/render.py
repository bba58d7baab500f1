"""Rendering transfer results: layouts, landmark overlay, streaming video export.

- :func:`layout_frame` makes one output frame: ``"target"`` (the result alone) or
  ``"side-by-side"`` (source | result, the source resized to the result's height).
- :func:`draw_landmarks` draws the markup's lines anti-aliased, coloured as the paper's
  Fig. 1: upper face red, lower face green, the shared points blue.
- :func:`export_video` writes frames from any iterator to H.264 through
  :class:`aamcore.io.video.reader.VideoWriter` (with a source clip's audio), one frame at a time;
  :func:`transfer_video` runs a whole transfer into a file that way.
"""

from __future__ import annotations

import itertools
import queue
import threading

import cv2
import numpy as np

from aamcore.errors import AamError
from aamcore.markup import IBUG68
from aamcore.progress import report
from aamcore.threads import single_threaded_blas, single_threaded_opencv

__all__ = ["LAYOUTS", "REGION_COLOURS", "layout_frame", "layout_size", "draw_landmarks",
           "render_frames", "transfer_video", "export_video"]

LAYOUTS = ("target", "side-by-side")

#: RGB colours of the face parts (paper Fig. 1).
REGION_COLOURS = {"upper": (230, 40, 40), "lower": (40, 200, 60), "shared": (40, 90, 255)}

_SHIFT = 4  # sub-pixel bits for cv2 drawing: points are floats


class RenderError(AamError):
    """A layout or export request that cannot be honoured."""


def _check_layout(layout: str) -> None:
    if layout not in LAYOUTS:
        raise RenderError(f"unknown layout {layout!r}; use one of {', '.join(LAYOUTS)}")


def layout_size(layout: str, source_size, result_size) -> tuple:
    """Output ``(width, height)`` of a layout, from the ``(width, height)`` of source and result."""
    _check_layout(layout)
    rw, rh = (int(v) for v in result_size)
    if layout == "target":
        return rw, rh
    sw, sh = (int(v) for v in source_size)
    return _scaled_width(sw, sh, rh) + rw, rh


def _scaled_width(w: int, h: int, height: int) -> int:
    return max(int(round(w * height / h)), 1)


def layout_frame(layout: str, source: np.ndarray | None, result: np.ndarray) -> np.ndarray:
    """One output frame of ``layout``.

    Parameters
    ----------
    layout : {"target", "side-by-side"}
    source : (h, w, 3) uint8 ndarray or None
        The source frame (needed for ``"side-by-side"``).
    result : (H, W, 3) uint8 ndarray
        The transferred frame.

    Returns
    -------
    (H, W') uint8 ndarray
        ``result`` itself for ``"target"``; ``[source | result]`` for ``"side-by-side"``, the
        source resized (area / linear interpolation) to height ``H``.
    """
    _check_layout(layout)
    if layout == "target":
        return result
    if source is None:
        raise RenderError("the side-by-side layout needs the source frame")
    H = result.shape[0]
    if source.shape[0] != H:
        w = _scaled_width(source.shape[1], source.shape[0], H)
        interp = cv2.INTER_AREA if source.shape[0] > H else cv2.INTER_LINEAR
        source = cv2.resize(source, (w, H), interpolation=interp)
    return np.concatenate([source, result], axis=1)


def _line_region(i: int, j: int, markup) -> str:
    """Region of a drawing line: lower if it touches a lower-only point, shared if both ends are."""
    ri, rj = markup.region(int(i)), markup.region(int(j))
    if "lower" in (ri, rj):
        return "lower"
    if ri == rj == "shared":
        return "shared"
    return "upper"


def draw_landmarks(image: np.ndarray, points, markup=IBUG68, thickness: int = 1,
                   radius: float = 1.5, copy: bool = True) -> np.ndarray:
    """Draw a markup's lines and points on an image, anti-aliased, coloured by face part.

    Parameters
    ----------
    image : (H, W, 3) uint8 RGB ndarray
    points : (n, 2) ndarray
        Landmarks in the image's pixels; a frame of NaN draws nothing.
    markup : Markup
    thickness : int
        Line width in pixels.
    radius : float
        Point radius in pixels (0: lines only).
    copy : bool
        Draw on a copy (default) or in place.

    Returns
    -------
    (H, W, 3) uint8 ndarray
    """
    out = np.ascontiguousarray(image.copy() if copy else image)
    pts = np.asarray(points, dtype=np.float64)
    if not np.isfinite(pts).all():
        return out
    p = np.round(pts * (1 << _SHIFT)).astype(np.int32)
    lines = markup.lines
    # Lower lines first so the red/blue upper lines and shared points stay on top.
    order = {"lower": 0, "upper": 1, "shared": 2}
    regions = [_line_region(i, j, markup) for i, j in lines]
    for k in sorted(range(len(lines)), key=lambda k: order[regions[k]]):
        i, j = lines[k]
        cv2.line(out, tuple(p[i]), tuple(p[j]), REGION_COLOURS[regions[k]], thickness,
                 cv2.LINE_AA, _SHIFT)
    if radius > 0:
        r = int(round(radius * (1 << _SHIFT)))
        for i in sorted(range(len(pts)), key=lambda i: order[markup.region(i)]):
            cv2.circle(out, tuple(p[i]), r, REGION_COLOURS[markup.region(i)], -1, cv2.LINE_AA, _SHIFT)
    return out


def render_frames(results, sources=None, layout: str = "target", overlay: bool = False):
    """Output frames of a stream of transfer results.

    Parameters
    ----------
    results : iterable of TransferResult
    sources : iterable of (image, points) or of images, optional
        The source frames, in step with ``results`` (needed for ``"side-by-side"``; with
        ``overlay`` and points given, the source landmarks are drawn too).
    layout : {"target", "side-by-side"}
    overlay : bool
        Draw the synthesised landmarks on the result.

    Yields
    ------
    (H, W, 3) uint8 ndarray
    """
    _check_layout(layout)
    if layout == "side-by-side" and sources is None:
        raise RenderError("the side-by-side layout needs the source frames")
    src_iter = iter(sources) if sources is not None else None
    for res in results:
        image = draw_landmarks(res.image, res.points) if overlay else res.image
        src = None
        if src_iter is not None:
            try:
                src = next(src_iter)
            except StopIteration:
                raise RenderError("fewer source frames than transfer results") from None
            if isinstance(src, tuple):
                src_img, src_pts = src
                src = draw_landmarks(src_img, src_pts) if overlay and src_pts is not None else src_img
        yield layout_frame(layout, src, image)


def transfer_video(transfer, source_frames, source_points, scene, out_path, fps, *, layout: str = "target",
                   overlay: bool = False, audio_from=None, progress=None, total=None, **writer_options) -> int:
    """A whole transfer, streaming: source frames -> parameters -> transfer -> layout -> ``.mp4``.

    Parameters
    ----------
    transfer : aamcore.transfer.synthesis.Transfer
    source_frames : iterable of (h, w, 3) uint8 ndarray
        The source clip's frames (e.g. ``VideoReader.iter_frames()``).
    source_points : iterable of (68, 2) ndarray
        Their landmarks (a track or annotations), in step with ``source_frames``; NaN for a
        lost frame (the last good frame's face is repeated).
    scene : iterable of (image, points), or one (image, points) tuple
        The target scene (see :func:`aamcore.transfer.synthesis.transfer_frames`).
    out_path, fps, audio_from, progress, total, **writer_options
        As :func:`export_video`.
    layout, overlay
        As :func:`render_frames`.

    Returns
    -------
    int
        Frames written: one per source frame.
    """
    from aamcore.transfer.synthesis import FrameProjector, transfer_frames

    _check_layout(layout)
    project = FrameProjector(transfer.source)
    keep = layout != "target" or overlay
    pending = []  # the one source frame in flight, for layouts that show it

    def params():
        # Frames and landmarks are two streams of one clip; the shorter ends the video.
        for image, pts in zip(source_frames, source_points, strict=False):
            pts = np.asarray(pts, dtype=np.float64)
            if keep:
                pending.append((image, pts))
            # A lost frame (NaN landmarks) yields None: transfer_frames repeats the last good one.
            yield project(image, pts) if np.isfinite(pts).all() else None

    def sources():
        # render_frames asks for a source right after the result it produced: exactly the
        # one frame params() handed over.
        while True:
            yield pending.pop(0)

    results = transfer_frames(transfer, params(), scene)
    frames = render_frames(results, sources(), layout, overlay) if keep else (r.image for r in results)
    # The frames are produced lazily inside export_video: one limit around it covers the
    # projection of every source frame (small products, slower with BLAS threads).
    with single_threaded_blas(), single_threaded_opencv():
        return export_video(frames, out_path, fps, audio_from=audio_from, progress=progress,
                            total=total, **writer_options)


def export_video(frames, out_path, fps, size=None, audio_from=None, progress=None, total=None,
                 **writer_options) -> int:
    """Write frames to an H.264 ``.mp4`` as they come (constant memory).

    Parameters
    ----------
    frames : iterable of (H, W, 3) uint8 ndarray
    out_path : str or Path
        Output ``.mp4``; appears only once complete (:class:`aamcore.io.video.reader.VideoWriter`).
    fps : float
        Frame rate (the source clip's).
    size : (width, height), optional
        Frame size; taken from the first frame if omitted.
    audio_from : str or Path, optional
        Clip whose audio is copied in (trimmed or padded to the video's length).
    progress : callable, optional
        ``progress(done, total)`` after every frame; may raise ``Cancelled`` (the partial
        file is removed).
    total : int, optional
        Expected frame count, passed to ``progress`` (unknown: ``done + 1`` until the end).
    **writer_options
        ``crf`` (default 18, visually lossless) and ``preset`` for the writer.  The preset
        defaults to ``"veryfast"``: at crf 18 it halves x264's cost per frame against
        ``"medium"`` (3.8 vs 7.4 ms CPU at 360x288) for files of about the same size.

    Returns
    -------
    int
        Frames written.
    """
    from aamcore.io.video.reader import VideoWriter

    writer_options.setdefault("preset", "veryfast")
    it = iter(frames)
    try:
        first = next(it)
    except StopIteration:
        raise RenderError(f"{out_path}: no frames to export") from None
    if size is None:
        size = (first.shape[1], first.shape[0])
    def tick(done, final=False):
        # Unknown length: a count that is never "finished" until the end.
        report(progress, done, total if total is not None else (done if final else done + 1))

    with VideoWriter(out_path, fps, size, audio_from=audio_from, **writer_options) as w:
        n = _write_behind(w, itertools.chain([first], it), tick)
    tick(n, final=True)
    return n


#: Frames made but not yet encoded, at most (a few: memory stays constant on long clips).
ENCODE_QUEUE = 4


def _write_behind(writer, frames, tick) -> int:
    """Encode ``frames`` with ``writer`` on a second thread while the caller's thread
    makes the next ones; returns how many were written.

    Why: colour conversion and x264 run in C with the GIL released (PyAV), so on two
    cores encoding overlaps synthesis instead of following it (demo clip: the whole
    ``aamcore transfer`` command ~15 % less wall time). The frames go to the encoder in
    order, one stream, so the file is the same as written inline. A frame must not be
    changed after it is yielded (every producer here yields a new array per frame).
    An error in either thread stops both; the writer's context then removes the
    partial file.
    """
    q: queue.Queue = queue.Queue(maxsize=ENCODE_QUEUE)
    failed: list = []

    def encode():
        try:
            while (frame := q.get()) is not None:
                writer.write(frame)
        except BaseException as e:  # handed to the caller's thread, raised there
            failed.append(e)
            while q.get() is not None:  # keep taking frames so the producer never blocks
                pass

    t = threading.Thread(target=encode, name="aamcore-encode", daemon=True)
    t.start()
    made = 0
    try:
        for frame in frames:
            if failed:
                break
            q.put(frame)
            made += 1
            tick(made)
    finally:
        q.put(None)
        t.join()
    if failed:
        raise failed[0]
    return writer.n_written
