"""The main job on the bundled demo: copy ``projects/demo`` and run ``aamcore run`` on the copy.

The bundled project stays untouched; the copy goes to ``out/demo-run`` (or
``--out``).  Prints where the exported videos are.
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--project", type=Path, default=ROOT / "projects" / "demo")
    ap.add_argument("--out", type=Path, default=ROOT / "out" / "demo-run")
    a = ap.parse_args(argv)
    if a.out.exists():
        shutil.rmtree(a.out)
    shutil.copytree(a.project, a.out, symlinks=False)
    rc = subprocess.run([sys.executable, "-m", "aamcore", "run", str(a.out)]).returncode
    if rc != 0:
        sys.exit(rc)
    # aamcore run has listed every video; say where the whole result lives.
    print(f"done: project {a.out}, videos in {a.out / 'exports'}")


if __name__ == "__main__":
    main()
