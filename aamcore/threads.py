"""The one BLAS-thread limiter of aamcore.

The library's matrix products are small (a fitting iteration ~10 MFLOP, a model build
~100 MFLOP, the SSIM filters, the GP's few-hundred-row kernels, the mappings'
cross-validation): a multi-threaded OpenBLAS spends longer waking and synchronising its
threads than computing, and on a loaded machine that costs 3-10x.  Every such call is
wrapped in :func:`single_threaded_blas`.
"""

from __future__ import annotations

import contextlib
import functools

try:  # threadpoolctl is a dependency; a controller that cannot inspect the loaded
    # libraries (an unusual BLAS build) leaves the threads as they are rather than fail
    from threadpoolctl import ThreadpoolController

    _POOL: ThreadpoolController | None = ThreadpoolController()
except Exception:  # pragma: no cover - depends on the BLAS build
    _POOL = None


def single_threaded_blas():
    """Context manager limiting BLAS to one thread (entering costs ~20 µs)."""
    if _POOL is None:
        return contextlib.nullcontext()
    return _POOL.limit(limits=1, user_api="blas")


def one_blas_thread(fn):
    """Decorator: run ``fn`` inside :func:`single_threaded_blas`."""

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        with single_threaded_blas():
            return fn(*args, **kwargs)

    return wrapper
