"""GUI latency on the demo project (offscreen): frame switch and point drag, median and p95.

Each measured step includes the synchronous repaint of the editor's viewport,
i.e. what a user waits for between a key press (or a mouse move) and the new
picture.  Works on a temporary copy of the demo project with temporary settings.

- ``frame_switch_warm``: Right-arrow through a clip after its off-thread decode
  (the thumbnail worker) has filled the frame cache: the normal case.
- ``frame_switch_cold_sequential``: the same with an empty cache (each frame
  decoded on demand, sequentially).
- ``frame_switch_cold_random``: random jumps with an empty cache (a seek and a
  GOP decode each): the worst case.
- ``drag_move``: one mouse-move event while dragging a point (live preview).
- ``drag_release``: the release that ends a drag: one undo command plus the
  atomic ``.pts`` save (fsync).

Usage: python benchmarks/gui_latency.py [--project projects/demo] [--repeats 3] [--save]
Target: frame_switch_warm median < 30 ms.  Always prints its JSON (``--json`` is accepted);
``--save`` writes ``benchmarks/results/gui_latency.json``.
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(HERE))
os.environ.setdefault("QT_QPA_PLATFORM", "offscreen")

import _results  # noqa: E402


def stats(samples_s) -> dict:
    import numpy as np

    ms = np.asarray(samples_s) * 1000.0
    return {
        "median_ms": round(float(np.median(ms)), 3),
        "p95_ms": round(float(np.percentile(ms, 95)), 3),
        "max_ms": round(float(ms.max()), 3),
        "n": int(len(ms)),
    }


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    _results.add_arguments(ap)
    ap.add_argument("--project", type=Path, default=ROOT / "projects" / "demo")
    ap.add_argument("--repeats", type=int, default=3)
    a = ap.parse_args(argv)
    bench = _results.Run("gui_latency")
    tmp = Path(tempfile.mkdtemp(prefix="gui-bench-"))
    os.environ["CURATOR_GUI_SETTINGS"] = str(tmp / "settings.ini")
    proj = tmp / "demo"
    shutil.copytree(a.project, proj, symlinks=True)

    import numpy as np
    from PySide6.QtCore import QPoint, Qt
    from PySide6.QtTest import QTest

    from curator_gui import errors
    from curator_gui.app import make_app
    from curator_gui.main_window import MainWindow
    from curator_gui.model.frames import FrameCache

    errors.suppress_dialogs(True)
    app = make_app()
    w = MainWindow()
    w.resize(1280, 800)
    w.show()
    app.processEvents()
    w.open_project(proj)
    s = w.session
    view = w.steps[0].view
    vp = view.viewport()
    subject = s.project.source
    clips = s.project.clip_names(subject)

    def switch(fn):
        t0 = time.perf_counter()
        fn()
        vp.repaint()  # synchronous paint: the picture the user sees
        return time.perf_counter() - t0

    # -- warm: wait for the clip decode to fill the cache, then step through it
    warm = []
    for _ in range(a.repeats):
        s.goto((subject, clips[0], 0))
        t0 = time.time()
        while not w._thumb_done and time.time() - t0 < 30:
            QTest.qWait(10)
        app.processEvents()
        for _ in range(s.project.clip(subject, clips[0]).n_frames - 1):
            warm.append(switch(lambda: s.step(1)))
            app.processEvents()

    # -- cold: an empty cache, no background decode
    def cold_cache():
        w._cancel_thumbnails()
        w.pool.waitForDone()
        w.frames.close()
        w.frames = FrameCache(s.project)
        w._thumb_done = True  # keep the prefetcher out too: measure decoding on demand

    cold_seq, cold_rand = [], []
    rng = np.random.default_rng(0)
    for r in range(a.repeats):
        clip = clips[(r + 1) % len(clips)]
        cold_cache()
        w._prefetch = lambda key: None
        s.goto((subject, clip, 0))
        for _ in range(40):
            cold_seq.append(switch(lambda: s.step(1)))
        cold_cache()
        w._prefetch = lambda key: None
        for i in rng.integers(0, 75, 40):
            cold_rand.append(switch(lambda i=i, clip=clip: s.goto((subject, clip, int(i)))))
    del w._prefetch

    # -- drag: press on the nose tip, 60 moves, release; repeated
    moves, releases = [], []
    s.goto((subject, *s.project.annotated_frames(subject)[0]))
    app.processEvents()
    for _ in range(a.repeats * 5):
        start = view.viewport_pos_of(30)
        QTest.mousePress(vp, Qt.MouseButton.LeftButton, Qt.KeyboardModifier.NoModifier, start)
        for k in range(1, 61):
            p = start + QPoint(int(round(10 * np.sin(k / 6))), k // 6)
            t0 = time.perf_counter()
            QTest.mouseMove(vp, p)
            vp.repaint()
            moves.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        QTest.mouseRelease(vp, Qt.MouseButton.LeftButton, Qt.KeyboardModifier.NoModifier, p)
        vp.repaint()
        releases.append(time.perf_counter() - t0)
        s.undo()

    out = {
        "project": os.path.relpath(a.project, ROOT),
        "platform": os.environ.get("QT_QPA_PLATFORM"),
        "viewport": [vp.width(), vp.height()],
        # other work on the machine skews the tails: see the provenance's load averages
        "frame_switch_warm": stats(warm),
        "frame_switch_cold_sequential": stats(cold_seq),
        "frame_switch_cold_random": stats(cold_rand),
        "drag_move": stats(moves),
        "drag_release": stats(releases),
        "target_frame_switch_median_ms": 30,
    }
    out["target_met"] = out["frame_switch_warm"]["median_ms"] < 30
    w.close()
    shutil.rmtree(tmp, ignore_errors=True)
    bench.finish(out, save=a.save, print_json=True, extra_versions=("PySide6-Essentials",))


if __name__ == "__main__":
    main()
