"""The background rebuild of the model in the loop (issue 16), as a child process.

``python -m curator_gui.model.rebuild PROJECT SUBJECT`` builds the subject's AAM from its
annotations and tracks all its clips (``aamcore.steps``), printing ``progress DONE TOTAL``
lines and, at the end, one ``result {json}`` line on stdout.  The editor starts it with a
``QProcess`` and kills it when the next edit makes its work stale.

Why a process and not a thread: model building and tracking run long stretches of
Python and numpy on one interpreter lock; on a loaded machine a worker thread kept the
editor's event loop waiting 60-300 ms at a time (``tests/gui/test_model_loop.py``
measures the longest stall).  A process shares no lock with the editor, and killing it is
a clean cancel: every file it writes is written atomically, and each clip's track is
saved whole or not at all.  It takes no project lock (the editor saves annotations
while it runs; it only reads them).
"""

from __future__ import annotations

import json
import sys
import time


def rebuild_and_track(project, subject, progress=None) -> dict:
    """Build the subject's AAM from its annotations, then track all its clips.

    Returns
    -------
    dict
        ``subject``, ``annotated``, ``frames``, ``lost``, ``seconds``.
    """
    from aamcore.steps.landmarks import track_subject
    from aamcore.steps.models import build_subject

    t0 = time.perf_counter()
    build_subject(project, subject, progress=progress)
    tracks = track_subject(project, subject, progress=progress)
    return {"subject": subject, "annotated": len(project.annotated_frames(subject)),
            "frames": int(sum(len(t.lost) for t in tracks.values())),
            "lost": int(sum(int((t.lost & ~t.annotated).sum()) for t in tracks.values())),
            "seconds": time.perf_counter() - t0}


def parse_line(line: str):
    """``("progress", (done, total))``, ``("result", dict)``, ``("error", text)`` or None."""
    line = line.strip()
    if line.startswith("progress "):
        parts = line.split()
        if len(parts) == 3 and parts[1].isdigit() and parts[2].isdigit():
            return "progress", (int(parts[1]), int(parts[2]))
    elif line.startswith("result "):
        return "result", json.loads(line[7:])
    elif line.startswith("error "):
        return "error", line[6:]
    return None


def main(argv=None) -> int:
    from aamcore.errors import AamError
    from aamcore.project.project import Project

    argv = sys.argv[1:] if argv is None else argv
    if len(argv) != 2:
        sys.stdout.write("error usage: python -m curator_gui.model.rebuild PROJECT SUBJECT\n")
        return 2
    last = [0.0]

    def progress(done, total):
        now = time.perf_counter()
        if now - last[0] > 0.1 or done == total:  # a line per 0.1 s is plenty for a bar
            last[0] = now
            sys.stdout.write(f"progress {int(done)} {int(total)}\n")
            sys.stdout.flush()

    try:
        result = rebuild_and_track(Project.open(argv[0]), argv[1], progress=progress)
    except AamError as e:
        sys.stdout.write(f"error {e}\n")
        return 2
    sys.stdout.write("result " + json.dumps(result) + "\n")
    sys.stdout.flush()
    return 0


if __name__ == "__main__":  # pragma: no cover - run by the editor as a child process
    sys.exit(main())
