"""Save a screenshot of each workflow step after landmarking to docs/screenshots/step_<name>.png.

Works on a temporary copy of the demo project (the demo is never changed) with
temporary settings, offscreen.  The copy is prepared through the pipeline:
both models built, the clips the preview uses tracked (``aamcore.steps.landmarks.track_subject``;
the other clips get their reference landmarks as tracks, which is all the
Reference and Correspondence steps need), automatic pairs, ridge / sparse /
theobald trained.  Pass ``--prepared DIR`` to reuse a project prepared earlier
(it is copied, not changed).

Usage: python scripts/step_screenshots.py [--project projects/demo] [--prepared DIR] [--out docs/screenshots]
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
os.environ.setdefault("QT_QPA_PLATFORM", "offscreen")

TRACKED = (("s1", "bbaf2n"), ("s23", "lrwp9a"))


def prepare(root: Path) -> None:
    import numpy as np

    from aamcore.fitting.tracking import Track
    from aamcore.project import store
    from aamcore.project.project import Project
    from aamcore.steps import correspondence, landmarks, mappings, models

    p = Project.open(root)
    for s in (p.source, p.target):
        print(f"building {s}", flush=True)
        models.build_subject(p, s)
        for c in p.clip_names(s):
            ref = p.reference_landmarks(s, c)
            lost = ~np.isfinite(ref).all(axis=(1, 2))
            store.save_track(p, s, c, Track.from_points(ref, lost))
    for s, c in TRACKED:
        print(f"tracking {s}/{c}", flush=True)
        landmarks.track_subject(p, s, [c])
    print("SSIM, automatic pairs, training", flush=True)
    correspondence.compute_ssim(p)
    correspondence.auto_accept(p, max_pairs=60)
    mappings.train(p, ["theobald", "ridge", "sparse"])


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--project", type=Path, default=ROOT / "projects" / "demo")
    ap.add_argument("--prepared", type=Path, help="a project already prepared by this script (--keep)")
    ap.add_argument("--keep", type=Path, help="also keep a copy of the prepared project here")
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "screenshots")
    a = ap.parse_args(argv)
    tmp = Path(tempfile.mkdtemp(prefix="step-shots-"))
    os.environ["CURATOR_GUI_SETTINGS"] = str(tmp / "settings.ini")
    proj = tmp / "demo"
    shutil.copytree(a.prepared or a.project, proj, symlinks=True)
    if a.prepared is None:
        prepare(proj)
        if a.keep:
            shutil.rmtree(a.keep, ignore_errors=True)
            shutil.copytree(proj, a.keep, symlinks=True)
    a.out.mkdir(parents=True, exist_ok=True)

    from PySide6.QtWidgets import QApplication

    from curator_gui import errors
    from curator_gui.app import make_app
    from curator_gui.main_window import MainWindow

    errors.suppress_dialogs(True)
    app = make_app()

    def wait(cond, timeout=300.0, what=""):
        t0 = time.monotonic()
        while not cond():
            app.processEvents()
            time.sleep(0.02)
            if time.monotonic() - t0 > timeout:
                raise SystemExit(f"timed out waiting for {what}")
        for _ in range(20):  # let layouts and pixmaps settle
            app.processEvents()
            time.sleep(0.01)

    def save(widget, name):
        path = a.out / f"step_{name}.png"
        widget.grab().save(str(path))
        print(f"saved {path}", flush=True)

    w = MainWindow()
    w.resize(1280, 820)  # the default window size (docs/GUI.md)
    w.show()
    assert w.open_project(proj)
    keys = [s.key for s in w.steps]

    def show(key):
        w.show_step(keys.index(key))
        return w.current_step()

    # Reference: the suggestions preselected, distances and EIs.
    st = show("reference")
    wait(lambda: all(p.data is not None and p.suggestion is not None and p.image.image() is not None
                     for p in st.panels), what="reference data")
    for p in st.panels:
        p.use_shown()  # the suggestion becomes the reference: the ratios read 1.00
    wait(lambda: all(p.data is not None and tuple(p.data.reference) == p.reference() for p in st.panels),
         what="reference reload")
    save(w, "reference")

    # Correspondences: a few pairs by hand, then the automatic ones listed.
    st = show("correspondences")
    wait(lambda: st.cands is not None and not st.bg.pending("thumbs"), what="SSIM and thumbnails")
    st.goto_row(st._first_open_row())
    for _ in range(3):
        st.accept_slot(0)
    wait(lambda: st.source_image.image() is not None and st.source_image.image().width() > 200, what="source frame")
    save(w, "correspondences")

    # Train: ridge retrained and evaluated (sparse's leave-one-out takes minutes), sparse's matrices (Fig. 7).
    st = show("train")
    for m in ("theobald", "sparse"):
        st.checks[m].setChecked(False)
    st.train()
    wait(lambda: not st.job.busy, timeout=900, what="training")
    wait(lambda: st.method_box.count() >= 3, what="saved mappings")
    st.method_box.setCurrentText("sparse")
    save(w, "train")
    # The other maps on the pairs as they are now (the three accepted by hand above), so the
    # Preview shows no "trained before the accepted pairs ... changed" note.
    from aamcore.steps import mappings as _mappings

    _mappings.train(w.project, ["theobald", "sparse"])
    w.refresh_status()

    # Preview: bbaf2n (unseen) onto the target, scrubbed to a frame with the mouth open.
    st = show("export")
    sel = st.selection()
    wait(lambda: sel in st.complete, timeout=600, what="transfer frames")
    wait(lambda: st.curves["lip"][0].getData()[0] is not None, what="dynamics")
    src = st.curves["lip"][0].getData()[1]
    import numpy as np

    st.show_frame(int(np.nanargmax(src)))
    save(w, "preview")
    # Two methods side by side: sparse and ridge on the same frames.
    st.compare_box.setCurrentIndex(st.compare_box.findData("ridge"))
    comp = st.compare_selection()
    wait(lambda: comp in st.complete, timeout=600, what="compared transfer")
    st.show_frame(int(np.nanargmax(src)))
    save(w, "preview_compare")
    st.compare_box.setCurrentIndex(0)

    # Export dialog, after an export.
    dlg = st.open_export()
    dlg.layout_side.setChecked(True)
    dlg.export()
    wait(lambda: not dlg.job.busy, timeout=600, what="export")
    save(dlg, "export")
    dlg.close()
    w.close()
    QApplication.processEvents()
    print(f"errors shown: {errors.ERRORS_SHOWN}")


if __name__ == "__main__":
    main()
