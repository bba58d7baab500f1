"""The one BLAS-thread limiter of aamcore.

The library's matrix products are small (a fitting iteration ~10 MFLOP, a model build
~100 MFLOP, the SSIM filters, the GP's few-hundred-row kernels, the mappings'
cross-validation): a multi-threaded OpenBLAS spends longer waking and synchronising its
threads than computing, and on a loaded machine that costs 3-10x.  Every such call is
wrapped in :func:`single_threaded_blas`.

The limit can only reach the BLAS libraries loaded when it is entered: numpy's OpenBLAS
comes with numpy, scipy's own copy only with ``scipy.linalg`` (often imported lazily, by
the GP or the sparse mapping).  A controller built once at import therefore missed
scipy's pools (a GP fit ran 9x slower, ``benchmarks/blas_limiter.py``), so the
controller is rebuilt whenever new modules have been imported since it was built
(``len(sys.modules)`` is the cheap sign of that; a rebuild costs under 3 ms).
"""

from __future__ import annotations

import contextlib
import functools
import sys
import threading

#: Set to False to leave BLAS threads alone (benchmarks measure the limit's effect).
ENABLED = True

_controller = None
_modules_seen = -1


def blas_controller():
    """The threadpoolctl controller of the BLAS libraries loaded now, or None.

    None when threadpoolctl cannot inspect the loaded libraries (an unusual BLAS
    build): the threads are then left as they are rather than fail.
    """
    global _controller, _modules_seen
    n = len(sys.modules)
    if n != _modules_seen:
        try:  # threadpoolctl is a dependency; only its inspection can fail
            from threadpoolctl import ThreadpoolController

            _controller = ThreadpoolController()
        except Exception:  # pragma: no cover - depends on the BLAS build
            _controller = None
        _modules_seen = len(sys.modules)
    return _controller


def single_threaded_blas():
    """Context manager limiting BLAS to one thread (entering costs ~20 µs)."""
    pool = blas_controller() if ENABLED else None
    if pool is None:
        return contextlib.nullcontext()
    return pool.limit(limits=1, user_api="blas")


def one_blas_thread(fn):
    """Decorator: run ``fn`` inside :func:`single_threaded_blas`."""

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        with single_threaded_blas():
            return fn(*args, **kwargs)

    return wrapper


_opencv_lock = threading.Lock()
_opencv_users = 0
_opencv_before = 1


@contextlib.contextmanager
def single_threaded_opencv():
    """Context manager running OpenCV's own parallel loops on the calling thread only.

    OpenCV splits a remap or a blur over all cores; on the transfer's ~300x300 face
    boxes the split costs more than it saves, and the second core is wanted by the
    encoder thread (``render._write_behind``).  The setting is process-wide: the first
    of overlapping users (two exports on two threads) sets it and the last one out puts
    the earlier value back, whatever order they leave in.
    """
    import cv2

    global _opencv_users, _opencv_before
    with _opencv_lock:
        if _opencv_users == 0:
            _opencv_before = cv2.getNumThreads()
            cv2.setNumThreads(1)
        _opencv_users += 1
    try:
        yield
    finally:
        with _opencv_lock:
            _opencv_users -= 1
            if _opencv_users == 0:
                cv2.setNumThreads(_opencv_before)
