"""Make the bundled demo project ``projects/demo`` from ``../shared/data``, using only the CLI.

Source s1: clips pripzn swwv9a lgbs8p bbaz5s swwj1a swiu6p annotated (every 5th
frame), bbaf2n lrbr4n unseen.  Target s23: priazn lrwp9a, annotated every 2nd
frame.  Every frame of every clip is also imported with ``--reference`` (for
evaluation only).  The landmarks are dlib's 68-point predictions shipped with the
data (see ../shared/data/README.md).  Running it again gives the same project,
byte for byte.

Usage: python scripts/make_demo_project.py [--data DIR] [--out DIR]
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SOURCE, TARGET = "s1", "s23"
SOURCE_ANNOTATED = ["pripzn", "swwv9a", "lgbs8p", "bbaz5s", "swwj1a", "swiu6p"]
SOURCE_UNSEEN = ["bbaf2n", "lrbr4n"]
TARGET_CLIPS = ["priazn", "lrwp9a"]
EVERY = {SOURCE: 5, TARGET: 2}


def aamcore(*args):
    """Run one ``aamcore`` command; stop on its first failure."""
    cmd = [sys.executable, "-m", "aamcore", *map(str, args)]
    print("$ aamcore " + " ".join(map(str, args)), flush=True)
    subprocess.run(cmd, check=True)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=ROOT.parent / "shared" / "data")
    ap.add_argument("--out", type=Path, default=ROOT / "projects" / "demo")
    a = ap.parse_args(argv)
    grid, marks = a.data / "grid", a.data / "landmarks"
    if a.out.exists():
        shutil.rmtree(a.out)
    src = [grid / SOURCE / f"{c}.mpg" for c in SOURCE_ANNOTATED + SOURCE_UNSEEN]
    tgt = [grid / TARGET / f"{c}.mpg" for c in TARGET_CLIPS]
    aamcore("init", a.out, "--source", SOURCE, *src, "--target", TARGET, *tgt)
    plan = [(SOURCE, c, c in SOURCE_ANNOTATED) for c in SOURCE_ANNOTATED + SOURCE_UNSEEN]
    plan += [(TARGET, c, True) for c in TARGET_CLIPS]
    for subject, clip, annotated in plan:
        track = marks / f"{subject}_{clip}.landmarks.json"
        aamcore("import-landmarks", a.out, "--subject", subject, "--clip", clip, track, "--reference")
        if annotated:
            aamcore(
                "import-landmarks", a.out, "--subject", subject, "--clip", clip, track,
                "--frames", f"every:{EVERY[subject]}",
            )
    print(f"demo project written to {a.out}")


if __name__ == "__main__":
    main()
