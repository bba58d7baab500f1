"""Screenshot of the Landmarks step's model-in-the-loop panel (issue 16), offscreen at 1280x820.

A new project from two of the demo's s1 clips (no landmarks), then the loop as a user runs
it: Suggest frames, five suggested frames predicted and put right (the demo's reference
points stand in for the user's drags), the background rebuild + re-track (a real child
process), then "Next frame to check" with the mouth selected (the scale / rotate handle
shows).  Saves ``docs/screenshots/13_annotation_loop.png``.

Usage: python scripts/annotation_loop_screenshot.py [--out docs/screenshots]
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
os.environ.setdefault("QT_QPA_PLATFORM", "offscreen")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "screenshots")
    a = ap.parse_args(argv)
    tmp = Path(tempfile.mkdtemp(prefix="loop-shot-"))
    os.environ["CURATOR_GUI_SETTINGS"] = str(tmp / "settings.ini")

    import numpy as np
    from PySide6.QtWidgets import QApplication

    from aamcore.project.project import Project
    from curator_gui import keymap

    demo = ROOT / "projects" / "demo"
    clips = [demo / "clips" / "s1" / f"{c}.mpg" for c in ("pripzn", "swwv9a")]
    root = tmp / "new"
    Project.create(root, source=("s1", clips), target=("s23", [demo / "clips" / "s23" / "priazn.mpg"]), link=True)
    demo_project = Project.open(demo)

    app = QApplication.instance() or QApplication([])
    from curator_gui.main_window import MainWindow

    w = MainWindow()
    w.resize(1280, 820)
    w.show()
    assert w.open_project(root)
    step, s = w.steps[0], w.session

    def wait(cond, timeout=300.0):
        t0 = time.time()
        while not cond():
            app.processEvents()
            time.sleep(0.01)
            if time.time() - t0 > timeout:
                raise SystemExit("timed out")

    step.suggest_frames()
    wait(lambda: step.suggested_list.count() > 0)
    for k in list(s.suggested)[:5]:
        s.goto(k)
        wait(lambda: s.doc.kind == "suggestion")
        s.move_points(list(range(68)), demo_project.reference_landmarks("s1", k.clip)[k.index])
    wait(lambda: step.loop.runs >= 1)
    keymap.next_to_check(s)
    keymap.select_mouth(s)
    wait(lambda: not w.activity.tasks, timeout=30.0)
    for _ in range(20):
        app.processEvents()
        time.sleep(0.02)
    a.out.mkdir(parents=True, exist_ok=True)
    path = a.out / "13_annotation_loop.png"
    w.grab().save(str(path))
    print(f"wrote {path} ({np.round(w.width())}x{np.round(w.height())})")
    w.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
