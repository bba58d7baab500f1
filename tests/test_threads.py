"""The BLAS limiter reaches every BLAS library, including ones loaded after aamcore."""

import json
import subprocess
import sys

# Imported in this order on purpose: aamcore.threads before numpy and before scipy's own
# OpenBLAS (scipy.linalg), as happens when the CLI starts and the GP loads scipy lazily.
CHILD = """
import aamcore.threads as T
import numpy, scipy.linalg
from threadpoolctl import threadpool_info
with T.single_threaded_blas():
    inside = [d["num_threads"] for d in threadpool_info() if d["user_api"] == "blas"]
outside = [d["num_threads"] for d in threadpool_info() if d["user_api"] == "blas"]
T.ENABLED = False
with T.single_threaded_blas():
    off = [d["num_threads"] for d in threadpool_info() if d["user_api"] == "blas"]
print(json.dumps({"inside": inside, "outside": outside, "off": off}))
"""


def _run(threads):
    env = {"OPENBLAS_NUM_THREADS": str(threads), "PATH": "/usr/bin:/bin"}
    out = subprocess.run([sys.executable, "-c", "import json\n" + CHILD], env=env,
                         capture_output=True, text=True, check=True)
    return json.loads(out.stdout)


def test_limit_reaches_libraries_loaded_after_import():
    got = _run(2)
    # numpy's and scipy's OpenBLAS are two libraries; both must be held to one thread.
    assert len(got["inside"]) >= 2
    assert got["inside"] == [1] * len(got["inside"])
    # ...and put back afterwards; disabled, the limit leaves the threads alone.
    assert got["outside"] == [2] * len(got["outside"])
    assert got["off"] == [2] * len(got["off"])


def test_opencv_limit_is_one_thread_inside_and_restored_after_an_error():
    import cv2
    import pytest

    import aamcore.threads as T

    before = cv2.getNumThreads()
    cv2.setNumThreads(2)
    try:
        with pytest.raises(RuntimeError), T.single_threaded_opencv():
            assert cv2.getNumThreads() == 1
            raise RuntimeError("inside")
        assert cv2.getNumThreads() == 2
    finally:
        cv2.setNumThreads(before)


def test_overlapping_opencv_limits_restore_the_setting_in_any_order():
    import cv2

    import aamcore.threads as T

    before = cv2.getNumThreads()
    cv2.setNumThreads(2)
    try:
        a, b = T.single_threaded_opencv(), T.single_threaded_opencv()
        a.__enter__()
        b.__enter__()  # a second export on another thread
        a.__exit__(None, None, None)  # the first one ends first
        assert cv2.getNumThreads() == 1  # the second still runs
        b.__exit__(None, None, None)
        assert cv2.getNumThreads() == 2  # not left at 1 for good
    finally:
        cv2.setNumThreads(before)
