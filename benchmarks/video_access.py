"""Benchmark of aamcore.io.video.reader: random-access latency and sequential decode speed.

Prints one JSON object (``--json`` is accepted); ``--save`` writes
``benchmarks/results/video_access.json``.  Usage::

    .venv/bin/python benchmarks/video_access.py [--save] [CLIP ...]

Without arguments it uses a GRID clip and an H.264 .mp4 made from it
(libx264 defaults: key frame every 250 frames at most, B-frames), so both the
MPEG-1 program stream path and the mp4 path are measured.
"""

from __future__ import annotations

import argparse
import random
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(HERE))

import _data as D  # noqa: E402
import _results  # noqa: E402
from aamcore.io.video.reader import VideoReader, VideoWriter, probe  # noqa: E402

GRID_CLIP = D.clip_path("s1", "pripzn")


def measure(path: Path, n_random: int = 200, seed: int = 0) -> dict:
    """Latencies of uncached random reads and the rate of a sequential pass."""
    t = time.perf_counter()
    info = probe(path)
    probe_ms = (time.perf_counter() - t) * 1000
    with VideoReader(path, cache_size=0) as r:  # no cache: every read decodes
        order = [random.Random(seed + k).randrange(len(r)) for k in range(n_random)]
        lat = []
        for i in order:
            t = time.perf_counter()
            r[i]
            lat.append((time.perf_counter() - t) * 1000)
        t = time.perf_counter()
        n = sum(1 for _ in r.iter_frames())
        seq_fps = n / (time.perf_counter() - t)
    return {
        "clip": path.name,
        "codec": info.codec,
        "frames": info.n_frames,
        "size": [info.width, info.height],
        "probe_ms": round(probe_ms, 2),
        "random_access_ms": {
            "median": round(float(np.median(lat)), 2),
            "p95": round(float(np.percentile(lat, 95)), 2),
            "n": n_random,
        },
        "sequential_fps": round(seq_fps, 1),
    }


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    _results.add_arguments(ap)
    ap.add_argument("clips", nargs="*", type=Path)
    a = ap.parse_args(argv)
    bench = _results.Run("video_access")
    paths = list(a.clips)
    with tempfile.TemporaryDirectory() as tmp:
        if not paths:
            D.require_shared_data()
            mp4 = Path(tmp) / "pripzn_x264.mp4"
            with VideoReader(GRID_CLIP) as r, VideoWriter(mp4, r.info.fps, (r.info.width, r.info.height)) as w:
                for _ in range(4):  # 300 frames, so that it holds more than one GOP's worth
                    for frame in r.iter_frames():
                        w.write(frame)
            paths = [GRID_CLIP, mp4]
        res = {"results": [measure(p) for p in paths]}
    bench.finish(res, save=a.save, print_json=True)


if __name__ == "__main__":
    main()
