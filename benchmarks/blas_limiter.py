"""Benchmark: which BLAS libraries ``aamcore.threads.single_threaded_blas`` actually limits.

aamcore holds BLAS to one thread around its small products (``aamcore/threads.py``).  The
limit can only reach the libraries its ``threadpoolctl`` controller knows.  This script
records, in a fresh process for each import order, the BLAS / OpenMP pools loaded and their
thread counts inside ``single_threaded_blas()``:

- ``aamcore_first``: ``import aamcore.threads`` before numpy / scipy / scikit-learn;
- ``numpy_first``: numpy first, then aamcore, then what the GP and the sparse mapping load
  (``scipy.linalg``, ``scipy.optimize``, ``sklearn.linear_model``);
- ``pipeline``: ``import aamcore.steps.run`` (what the CLI imports), then the same.

and, in the ``numpy_first`` order, the time of a GP-sized Cholesky (``scipy.linalg.cho_factor``
of a 600 x 600 matrix, the convolution GP's block size) inside the limiter against inside
``threadpoolctl.threadpool_limits(1)`` (which inspects the libraries loaded at the time of
the call), side by side.

Usage: python benchmarks/blas_limiter.py [--json] [--save]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

import _results  # noqa: E402

LATER = "import numpy, scipy.linalg, scipy.optimize, sklearn.linear_model"
ORDERS = {
    "aamcore_first": "import aamcore.threads as T\n" + LATER,
    "numpy_first": "import numpy\nimport aamcore.threads as T\n" + LATER,
    "pipeline": "import aamcore.steps.run\nimport aamcore.threads as T\n" + LATER,
}

CHILD = '''
{imports}
import json, time
from threadpoolctl import threadpool_info, threadpool_limits

def pools():
    return [{{"api": d["internal_api"], "version": d["version"], "file": d["filepath"].rsplit("/", 1)[-1],
              "threads": d["num_threads"]}} for d in threadpool_info()]

pool = T.blas_controller()
out = {{"controller_knows": [c.filepath.rsplit("/", 1)[-1] for c in (pool.lib_controllers if pool else [])],
        "outside": pools()}}
with T.single_threaded_blas():
    out["inside_single_threaded_blas"] = pools()
with threadpool_limits(1, user_api="blas"):
    out["inside_threadpool_limits_1"] = pools()
if {timing}:
    import numpy as np
    import scipy.linalg as sl
    rng = np.random.default_rng(0)
    a = rng.standard_normal((600, 600)); a = a @ a.T + 600 * np.eye(600)
    def run():
        t, c = time.perf_counter(), time.process_time()
        for _ in range(20):
            sl.cho_factor(a)
        return (time.perf_counter() - t) / 20 * 1e3, (time.process_time() - c) / 20 * 1e3
    res = {{"single_threaded_blas": [], "threadpool_limits_1": []}}
    for _ in range(5):  # interleaved
        with T.single_threaded_blas():
            res["single_threaded_blas"].append(run())
        with threadpool_limits(1, user_api="blas"):
            res["threadpool_limits_1"].append(run())
    med = lambda v, i: sorted(x[i] for x in v)[len(v) // 2]  # noqa: E731
    out["cho_factor_600_ms"] = {{k: {{"wall": med(v, 0), "cpu": med(v, 1)}} for k, v in res.items()}}
print(json.dumps(out))
'''


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    _results.add_arguments(ap)
    args = ap.parse_args(argv)
    run = _results.Run("blas_limiter")
    res = {}
    for name, imports in ORDERS.items():
        code = CHILD.format(imports=imports, timing=name == "numpy_first")
        p = subprocess.run([sys.executable, "-c", code], cwd=HERE.parent, capture_output=True, text=True)
        if p.returncode:
            sys.stderr.write(p.stderr)
            raise SystemExit(f"{name} failed")
        res[name] = json.loads(p.stdout)
        limited = [d["file"] for d in res[name]["inside_single_threaded_blas"]
                   if d["api"] == "openblas" and d["threads"] == 1]
        blas = [d["file"] for d in res[name]["outside"] if d["api"] == "openblas"]
        res[name]["openblas_limited_by_single_threaded_blas"] = f"{len(limited)} of {len(blas)}"
    run.finish(res, save=args.save, print_json=args.json)
    if not args.json:
        for k, v in res.items():
            print(k, v["openblas_limited_by_single_threaded_blas"], v.get("cho_factor_600_ms", ""))


if __name__ == "__main__":
    main()
