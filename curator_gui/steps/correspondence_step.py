"""Step: correspondence pairs (METHOD.md §4; paper §4.3-4.4, Fig. 3).

For the current source frame: its image and Expression Image on the left, the
top K target candidates (SSIM of EIs >= delta) with their scores on the right.
The SSIM matrix is computed once (``pipeline.compute_ssim``, off the UI thread,
cached in the project); moving the delta slider only re-thresholds it
(``pipeline.candidates(..., ssim=matrix)``, a few milliseconds of numpy on the
matrix in memory), so the counts update live.

Accept with a click on a candidate or Enter (the selected one, first by
default), skip with S, undo / redo with Ctrl+Z / Ctrl+Shift+Z (``ChangePairs`` commands on the
window's undo stack; ``PairSet`` is plain data);
every change is saved at once (``pipeline.save_pairs``).  "Choose N
automatically" runs ``pipeline.auto_accept``.
"""

from __future__ import annotations

import numpy as np
from PySide6.QtCore import QSize, Qt, Signal
from PySide6.QtGui import QIcon, QKeySequence, QPixmap
from PySide6.QtWidgets import (
    QFrame,
    QHBoxLayout,
    QLabel,
    QListView,
    QListWidget,
    QListWidgetItem,
    QPushButton,
    QSizePolicy,
    QSlider,
    QSpinBox,
    QVBoxLayout,
)

from aamcore.correspondence.pairs import Pair
from aamcore.errors import AamError
from aamcore.project.store import load_pairs, save_pairs
from aamcore.steps.correspondence import (
    auto_accept,
    busiest_target,
    candidates,
    compute_ssim,
    expression_data,
    pair_warnings,
)
from curator_gui.errors import show_error
from curator_gui.model.commands import ChangePairs
from curator_gui.model.readiness import pairs_blocker
from curator_gui.steps.base import StepWidget, reset_job, warning_label
from curator_gui.widgets.elided_label import ElidedLabel
from curator_gui.widgets.tools import (
    MUTED,
    TITLE,
    Background,
    FrameSlider,
    ImageView,
    JobBar,
    _guard,
    ei_view,
    face_crop,
    frame_id_text,
    panel,
    side_by_side,
)

#: Side of the face thumbnails kept in memory (square crops around the landmarks, 77 kB each).
THUMB_SIZE = 160
SOURCE_SIZE = 360  # the current source face
SLIDER_STEPS = 1000  # delta in [0, 1] at 0.001


class CandidateCard(QFrame):
    """One candidate target frame: thumbnail, EI and SSIM; a click accepts it."""

    clicked = Signal(int)

    def __init__(self, slot: int):
        super().__init__()
        self.slot = slot
        self.setObjectName("card")
        self.setCursor(Qt.CursorShape.PointingHandCursor)
        lay = QVBoxLayout(self)
        lay.setContentsMargins(6, 6, 6, 6)
        lay.setSpacing(4)
        self.head = QLabel()
        self.head.setStyleSheet("font-weight: 600;")
        self.head.setSizePolicy(QSizePolicy.Policy.Ignored, QSizePolicy.Policy.Preferred)
        self.head.setMinimumWidth(60)
        self.image = ImageView("", QSize(72, 72))
        self.image.setMaximumHeight(260)
        self.image.setAttribute(Qt.WidgetAttribute.WA_TransparentForMouseEvents)
        # EI above the score, not beside it: five cards must fit a 1024-pixel window.
        row = QVBoxLayout()
        row.setSpacing(2)
        self.ei = ei_view(56)
        self.ei.setAttribute(Qt.WidgetAttribute.WA_TransparentForMouseEvents)
        self.score = QLabel()
        self.score.setStyleSheet("font-size: 15px; font-weight: 600;")
        self.score.setAlignment(Qt.AlignmentFlag.AlignCenter)
        row.addWidget(self.ei, 0, Qt.AlignmentFlag.AlignHCenter)
        row.addWidget(self.score)
        lay.addWidget(self.head)
        lay.addWidget(self.image, 1)
        lay.addLayout(row)
        self.target = None
        self.set_state(selected=False, accepted=False)

    def set_state(self, selected: bool, accepted: bool) -> None:
        border = "#34c759" if accepted else ("#0a84ff" if selected else "#3a3a3e")
        width = 2 if (accepted or selected) else 1
        bg = "#1f2a22" if accepted else "#242428"
        self.setStyleSheet(f"#card {{ border: {width}px solid {border}; border-radius: 6px; background: {bg}; }}")

    def mousePressEvent(self, event) -> None:
        if event.button() == Qt.MouseButton.LeftButton and self.target is not None:
            self.clicked.emit(self.slot)
        super().mousePressEvent(event)


class CorrespondenceStep(StepWidget):
    """Review the SSIM-ranked candidates and accept at most one target frame per source frame."""

    key = "correspondences"
    title = "Correspondences"
    summary = ("Accept at most one target frame per source frame among the SSIM-ranked candidates "
               "(or accept automatically).")
    uses_frame_strip = False

    def __init__(self, window, parent=None):
        super().__init__(window, parent)
        self.setFocusPolicy(Qt.FocusPolicy.StrongFocus)
        self.project = None
        self.bg = Background(self)
        self.ssim = None
        self.source_data = self.target_data = None
        self.cands = None
        self.pairs = None
        self.row = 0
        self.selected = 0
        self.thumbs: dict = {}  # (subject, clip, index) -> QImage
        self._points: dict = {}  # (subject, clip, index) -> (68, 2) landmarks (for the face crops)
        self._icons: dict = {}  # (source id, target id) -> QIcon of the pair
        self._ei_row: dict = {}
        self._loaded = False
        self._refs = None

        lay = QVBoxLayout(self)
        lay.setContentsMargins(12, 10, 12, 10)
        top = QHBoxLayout()
        t = QLabel("Correspondences")
        t.setStyleSheet("font-size: 18px; font-weight: 600;")
        top.addWidget(t)
        top.addSpacing(12)
        self.compute_button = QPushButton("Compute SSIM")
        self.compute_button.setToolTip(
            "SSIM of every source EI against every target EI (pipeline.compute_ssim; cached)")
        self.compute_button.clicked.connect(self.compute)
        top.addWidget(self.compute_button)
        self.job = JobBar()
        top.addWidget(self.job, 1)
        lay.addLayout(top)

        drow = QHBoxLayout()
        drow.addWidget(QLabel("Threshold δ"))
        self.delta_slider = QSlider(Qt.Orientation.Horizontal)
        self.delta_slider.setRange(0, SLIDER_STEPS)
        self.delta_slider.setPageStep(20)
        self.delta_slider.valueChanged.connect(self._delta_moved)
        self.delta_label = QLabel("δ = -")
        self.delta_label.setMinimumWidth(70)
        self.delta_label.setStyleSheet("font-weight: 600;")
        self.counts_label = QLabel()
        self.counts_label.setStyleSheet(MUTED)
        self.counts_label.setSizePolicy(QSizePolicy.Policy.Ignored, QSizePolicy.Policy.Preferred)
        self.counts_label.setWordWrap(True)  # two lines in a narrow window rather than cut off
        drow.addWidget(self.delta_slider, 2)
        drow.addWidget(self.delta_label)
        drow.addWidget(self.counts_label, 3)
        drow.addWidget(QLabel("Show top"))
        self.k_spin = QSpinBox()
        self.k_spin.setRange(1, 10)
        self.k_spin.setValue(5)
        self.k_spin.valueChanged.connect(self._k_changed)
        drow.addWidget(self.k_spin)
        lay.addLayout(drow)
        self.missing = warning_label()
        lay.addWidget(self.missing)

        mid = QHBoxLayout()
        # -- the source frame
        left, ll = panel("srcPanel")
        # Titles name the subjects: elided, so that long names never widen the step.
        self.source_title = ElidedLabel("Source frame")
        self.source_title.setStyleSheet(TITLE)
        ll.addWidget(self.source_title)
        self.source_image = ImageView("Compute SSIM to start", QSize(150, 140))
        ll.addWidget(self.source_image, 1)
        srow = QHBoxLayout()
        self.source_ei = ei_view(72)
        srow.addWidget(self.source_ei)
        self.source_info = QLabel()
        self.source_info.setWordWrap(True)
        self.source_info.setAlignment(Qt.AlignmentFlag.AlignTop | Qt.AlignmentFlag.AlignLeft)
        srow.addWidget(self.source_info, 1)
        ll.addLayout(srow)
        self.row_slider = FrameSlider()
        self.row_slider.valueChanged.connect(lambda v: self.goto_row(v))
        ll.addWidget(self.row_slider)
        nav = QHBoxLayout()
        self.prev_button = QPushButton("◀ Previous")
        self.skip_button = QPushButton("Skip ▶")
        self.skip_button.setToolTip("Next source frame with candidates, accepting nothing (S)")
        self.prev_button.clicked.connect(lambda: self.goto_row(self.row - 1))
        self.skip_button.clicked.connect(self.skip)
        nav.addWidget(self.prev_button)
        nav.addWidget(self.skip_button)
        ll.addLayout(nav)
        mid.addWidget(left, 2)

        # -- the candidates
        right, rl = panel("candPanel")
        self.cand_title = ElidedLabel("Target candidates")
        self.cand_title.setStyleSheet(TITLE)
        rl.addWidget(self.cand_title)
        self.cards_row = QHBoxLayout()
        self.cards_row.setSpacing(8)
        self.cards: list = []
        rl.addLayout(self.cards_row)
        self.none_label = QLabel()
        self.none_label.setAlignment(Qt.AlignmentFlag.AlignCenter)
        self.none_label.setStyleSheet(MUTED + "font-size: 14px;")
        self.none_label.hide()
        rl.addWidget(self.none_label)
        hint = QLabel("Click a candidate or press Enter to accept it (1-9, ↑↓ select)  ·  S skip  ·  ←/→ frames  ·  "
                      "Ctrl+Z / Ctrl+Shift+Z undo / redo  ·  Delete removes this frame's pair")
        hint.setWordWrap(True)
        hint.setStyleSheet(MUTED + "font-size: 11px;")
        rl.addWidget(hint)
        mid.addWidget(right, 5)
        lay.addLayout(mid, 1)

        # -- accepted pairs
        prow = QHBoxLayout()
        self.pairs_title = QLabel("Accepted pairs")
        self.pairs_title.setStyleSheet(TITLE)
        self.pairs_count = ElidedLabel()
        self.pairs_count.setStyleSheet(MUTED)
        prow.addWidget(self.pairs_title)
        prow.addWidget(self.pairs_count, 1)
        self.undo_button = QPushButton("Undo")
        self.redo_button = QPushButton("Redo")
        self.remove_button = QPushButton("Remove pair")
        self.undo_button.clicked.connect(self.undo)
        self.redo_button.clicked.connect(self.redo)
        self.remove_button.clicked.connect(self.remove_selected_pair)
        self.clear_button = QPushButton("Clear all")
        self.clear_button.setToolTip("Remove every pair (one undo step)")
        self.clear_button.clicked.connect(self.clear_pairs)
        # The style makes every text button at least 80 px; these short ones may shrink to
        # their text where the row is narrow (it was 705 px, the widest row of the step).
        for b in (self.undo_button, self.redo_button, self.clear_button):
            b.setMinimumWidth(b.fontMetrics().horizontalAdvance(b.text()) + 16)
        prow.addWidget(self.undo_button)
        prow.addWidget(self.redo_button)
        prow.addWidget(self.remove_button)
        prow.addWidget(self.clear_button)
        prow.addSpacing(10)
        prow.addWidget(QLabel("N"))
        self.n_spin = QSpinBox()
        self.n_spin.setRange(1, 10000)
        self.n_spin.setValue(100)
        prow.addWidget(self.n_spin)
        self.auto_button = QPushButton("Choose N automatically")
        self.remove_button.setToolTip("Remove the pair selected in the list (or the current frame's: Delete)")
        self.auto_button.setToolTip("pipeline.auto_accept: pairs that cover the range of expressions; "
                                    "replaces earlier automatic pairs, keeps yours")
        self.auto_button.clicked.connect(self.auto_choose)
        prow.addWidget(self.auto_button)
        # Under both panels, full width: the row of pair actions never pushes the step sideways.
        lay.addLayout(prow)
        self.pair_list = QListWidget()
        self.pair_list.setViewMode(QListView.ViewMode.IconMode)
        self.pair_list.setFlow(QListView.Flow.LeftToRight)
        self.pair_list.setWrapping(True)
        self.pair_list.setResizeMode(QListView.ResizeMode.Adjust)
        self.pair_list.setIconSize(QSize(2 * 64 + 4, 64))
        self.pair_list.setGridSize(QSize(2 * 64 + 24, 104))
        self.pair_list.setWordWrap(True)
        self.pair_list.setSpacing(2)
        self.pair_list.setMovement(QListView.Movement.Static)
        self.pair_list.setFocusPolicy(Qt.FocusPolicy.NoFocus)
        self.pair_list.itemClicked.connect(self._pair_clicked)
        self.pair_list.setFixedHeight(118)  # one row of pairs; more scroll
        lay.addWidget(self.pair_list)

        # Ctrl+Z / Ctrl+Shift+Z are the window's Edit > Undo / Redo here as in every step (one
        # history, said in the status bar); a shortcut of the step's own made them ambiguous.
        self._set_k(5)
        window.undo_stack.indexChanged.connect(lambda _: _guard(self._update_buttons)())
        self._update_buttons()

    # ================================================================ hooks
    def project_changed(self, project, session) -> None:
        self.bg.forget()
        reset_job(self.job)
        self.project = project
        self.missing.clear()
        self.missing.hide()
        self._blocker = None
        self.none_label.hide()
        self.pair_list.clear()
        self.ssim = self.source_data = self.target_data = self.cands = None
        self.thumbs = {}
        self._icons = {}
        self._points = {}
        self._ei_row = {}
        self.row = self.selected = 0
        self._loaded = False
        self.pairs = None
        if project is not None:
            self.k_spin.blockSignals(True)
            self.k_spin.setValue(int(project.settings.get("top_k", 5) or 5))
            self.k_spin.blockSignals(False)
            self._set_k(self.k_spin.value())
            self.n_spin.setValue(int(project.settings.get("auto_pairs", 100) or 100))
            self._load_pairs()
        self.source_image.set_image(None)
        self.refresh()
        if project is not None and self.window.current_step() is self:
            self.activated()

    def activated(self) -> None:
        if self.project is None:
            return
        status = self.window.status
        why = pairs_blocker(status) if status is not None else None
        self._blocker = why
        self.missing.setText(("Needs: " + why) if why else "")
        self.missing.setVisible(bool(why))
        self._update_buttons()
        refs = self._references()
        known = status is not None  # not known: nothing is started on a guess
        if known and why is None and not self.job.busy and (not self._loaded or refs != self._refs):
            # First visit, or a reference frame changed since (every EI changes with it).
            self._loaded = True
            self.compute()  # fast when cached; the bar shows the work otherwise
        self.setFocus(Qt.FocusReason.OtherFocusReason)

    _blocker = None

    def status_changed(self, status) -> None:
        why = pairs_blocker(status) if status is not None else None
        was, self._blocker = self._blocker, why
        self.missing.setText(("Needs: " + why) if why else "")
        self.missing.setVisible(bool(why))
        self._update_buttons()
        if was and not why and self.window.current_step() is self:
            self.activated()  # landmarks everywhere now: compute at once

    # ================================================================ data
    def _references(self):
        pr = self.project
        return (pr.reference_frame(pr.source), pr.reference_frame(pr.target)) if pr is not None else None

    def _load_pairs(self) -> None:
        lp = load_pairs
        if lp is None:
            from aamcore.correspondence.pairs import PairSet

            self.pairs = PairSet()
            return
        try:
            self.pairs = lp(self.project)
        except AamError as e:
            from aamcore.correspondence.pairs import PairSet

            self.pairs = PairSet()
            show_error(self.window, e)

    def compute(self) -> None:
        """Expression data of both subjects and the SSIM matrix, off the UI thread."""
        cs, ed = compute_ssim, expression_data
        if cs is None or ed is None:
            return
        pr = self.project
        self._refs = self._references()

        def work(progress):
            src = ed(pr, pr.source)
            tgt = ed(pr, pr.target)
            return src, tgt, cs(pr, progress, source=src, target=tgt)

        self.compute_button.setEnabled(False)
        self.job.run(work, label="Computing the SSIM matrix", on_result=self._ssim_ready)
        self.job.finished.connect(self._job_finished)

    def _job_finished(self) -> None:
        try:
            self.job.finished.disconnect(self._job_finished)
        except (RuntimeError, TypeError):
            pass
        self._update_buttons()

    def _ssim_ready(self, out) -> None:
        self.source_data, self.target_data, self.ssim = out
        self._ei_row = {
            "source": {tuple(f): k for k, f in enumerate(self.source_data.frame_ids)},
            "target": {tuple(f): k for k, f in enumerate(self.target_data.frame_ids)},
        }
        self.compute_button.setText("Recompute SSIM")
        n = len(self.ssim.source_ids)
        self.row_slider.blockSignals(True)
        self.row_slider.setRange(0, max(n - 1, 0))
        self.row_slider.blockSignals(False)
        # The default delta (from the data), then the slider drives it.
        self._recandidate(None)
        self._start_thumbnails()
        self.goto_row(min(self.row, n - 1) if self.row else self._first_open_row())

    def _recandidate(self, delta) -> None:
        fn = candidates
        if fn is None or self.ssim is None:
            return
        try:
            # Thresholding the matrix in memory: no disk, no SSIM; milliseconds.
            self.cands = fn(self.project, delta=delta, top_k=self.k_spin.value(), ssim=self.ssim)
        except AamError as e:
            show_error(self.window, e)
            return
        self.delta_slider.blockSignals(True)
        self.delta_slider.setValue(int(round(self.cands.delta * SLIDER_STEPS)))
        self.delta_slider.blockSignals(False)
        self._show_counts()
        self.refresh()

    def _delta_moved(self, v: int) -> None:
        if self.ssim is None:
            return
        self._recandidate(v / SLIDER_STEPS)

    def _k_changed(self, k: int) -> None:
        self._set_k(k)
        if self.ssim is not None:
            self._recandidate(self.cands.delta if self.cands is not None else None)

    def _set_k(self, k: int) -> None:
        while len(self.cards) < k:
            c = CandidateCard(len(self.cards))
            c.clicked.connect(self.accept_slot)
            self.cards.append(c)
            self.cards_row.addWidget(c, 1)
        for i, c in enumerate(self.cards):
            c.setVisible(i < k)

    def _show_counts(self) -> None:
        c = self.cands
        if c is None:
            self.delta_label.setText("δ = -")
            self.counts_label.clear()
            return
        counts = np.asarray(c.counts)
        self.delta_label.setText(f"δ = {c.delta:.3f}")
        none = int((counts == 0).sum())
        text = (f"candidates per source frame: median {int(np.median(counts))}, max {int(counts.max())}  ·  "
                f"{none} of {len(counts)} frames have none")
        self.counts_label.setText(text)
        self.counts_label.setToolTip(text)

    # ================================================================ thumbnails
    def _start_thumbnails(self) -> None:
        """Decode the training clips once, sequentially, into face thumbnails (off the UI thread)."""
        pr = self.project
        todo = []
        points = {}
        for subject, data in ((pr.source, self.source_data), (pr.target, self.target_data)):
            for fid, pts in zip(data.frame_ids, data.points, strict=True):
                points[(subject, fid[0], int(fid[1]))] = pts
            for clip in sorted({c for c, _ in data.frame_ids}):
                todo.append((subject, clip))
        self._points = points
        self._icons = {}
        thumbs = self.thumbs

        def work(progress):
            from aamcore.io.video.reader import VideoReader

            for k, (subject, clip) in enumerate(todo):
                with VideoReader(pr.clip_path(subject, clip)) as r:
                    for i, frame in enumerate(r.iter_frames()):
                        key = (subject, clip, i)
                        if key in points:
                            thumbs[key] = face_crop(frame, points[key], THUMB_SIZE)
                progress(k + 1, len(todo))
            return len(todo)

        self.bg.call("thumbs", work, with_progress=True, quiet=True,
                     on_result=lambda _: (self.refresh(), self._fill_pairs()))
        w = self.bg._latest.get("thumbs")
        if w is not None:
            w.signals.progress.connect(_guard(lambda d, t: (self.refresh(), self._fill_pairs())))

    def _thumb(self, subject, fid):
        return self.thumbs.get((subject, fid[0], int(fid[1])))

    # ================================================================ navigation
    def _first_open_row(self) -> int:
        if self.cands is None:
            return 0
        for r in range(len(self.cands.source_ids)):
            if self.cands.counts[r] > 0 and tuple(self.cands.source_ids[r]) not in self.pairs:
                return r
        return 0

    def goto_row(self, r: int) -> None:
        if self.ssim is None:
            return
        n = len(self.ssim.source_ids)
        r = max(0, min(int(r), n - 1))
        if r != self.row:
            self.selected = 0
        self.row = r
        self.row_slider.blockSignals(True)
        self.row_slider.setValue(r)
        self.row_slider.blockSignals(False)
        fid = tuple(self.ssim.source_ids[r])
        self._fetch_source(fid)
        p = self.pairs.get(fid) if self.pairs is not None else None
        if p is not None and self.cands is not None:
            # Preselect the accepted candidate, if it is among those shown.
            for k, j in enumerate(self.cands.indices[r]):
                if j >= 0 and tuple(self.cands.target_ids[j]) == p.target:
                    self.selected = k
        self.refresh()

    def skip(self) -> None:
        """Next source frame with candidates (wrapping), accepting nothing."""
        if self.cands is None:
            return
        n = len(self.cands.source_ids)
        for step in range(1, n + 1):
            r = (self.row + step) % n
            if self.cands.counts[r] > 0:
                self.goto_row(r)
                return

    def current_source(self):
        return tuple(self.ssim.source_ids[self.row]) if self.ssim is not None else None

    def _fetch_source(self, fid) -> None:
        key = (self.project.source, fid[0], int(fid[1]))
        frames = self.window.frames
        if frames is None:
            return
        pts = self._points.get(key)
        f = frames.peek(key)
        if f is not None:
            self.source_image.set_image(face_crop(f, pts, SOURCE_SIZE))
            return
        t = self.thumbs.get(key)
        self.source_image.set_image(t)  # the small one first, the full frame when decoded
        self.bg.call("source", frames.get, key, quiet=True,
                     on_result=lambda img, fid=fid: self.current_source() == fid
                     and self.source_image.set_image(face_crop(img, pts, SOURCE_SIZE)))

    # ================================================================ accepting
    def accept_slot(self, slot: int) -> None:
        """Accept candidate ``slot`` (0 = best) of the current source frame, then go to the next."""
        if self.cands is None or self.pairs is None:
            return
        j = int(self.cands.indices[self.row][slot]) if slot < self.cands.indices.shape[1] else -1
        if j < 0:
            return
        src = self.current_source()
        tgt = tuple(self.cands.target_ids[j])
        score = float(self.cands.scores[self.row][slot])
        new = Pair((str(src[0]), int(src[1])), (str(tgt[0]), int(tgt[1])), score, "manual")
        self._change([(new.source, self.pairs.get(src), new)],
                     f"Accept {frame_id_text(src)} → {frame_id_text(tgt)} (SSIM {score:.3f})", jump=False)
        self.skip_to_next_open()

    def skip_to_next_open(self) -> None:
        n = len(self.cands.source_ids)
        for step in range(1, n + 1):
            r = (self.row + step) % n
            if self.cands.counts[r] > 0 and tuple(self.cands.source_ids[r]) not in self.pairs:
                self.goto_row(r)
                return
        self.refresh()

    def remove_current_pair(self) -> None:
        src = self.current_source()
        if src is None or self.pairs is None or src not in self.pairs:
            return
        self._change([(self.pairs.get(src).source, self.pairs.get(src), None)],
                     f"Remove the pair of {frame_id_text(src)}")

    def remove_selected_pair(self) -> None:
        item = self.pair_list.currentItem()
        if item is None:
            self.remove_current_pair()
            return
        src = item.data(Qt.ItemDataRole.UserRole)
        if src in self.pairs:
            p = self.pairs.get(src)
            self._change([(p.source, p, None)], f"Remove the pair of {frame_id_text(src)}")

    def clear_pairs(self) -> None:
        """Remove every pair (one undo step)."""
        if self.pairs is None or not len(self.pairs):
            return
        self._change([(p.source, p, None) for p in self.pairs], f"Clear all {len(self.pairs)} pairs")

    def _snapshot(self) -> dict:
        return {p.source: p for p in self.pairs} if self.pairs is not None else {}

    def _change(self, changes, text: str, jump: bool = True) -> None:
        """One undoable change of the pairs, on the window's undo stack (applied and saved at once)."""
        changes = [c for c in changes if c[1] != c[2]]
        if not changes or self.pairs is None:
            return
        self._jump = False  # the first apply is the user's own action: no jump
        self.window.undo_stack.push(ChangePairs(self.pairs, changes, text, self._pairs_applied))
        self._jump = True

    _jump = True

    def _pairs_applied(self, sources, text: str) -> None:
        """After a change, an undo or a redo: save, and show the frame it changed (if one)."""
        if self.project is None:
            return
        self._save(text)
        if self._jump and len(sources) == 1 and self.ssim is not None:
            try:
                self.goto_row(self.ssim.source_ids.index(tuple(sources[0])))
                return
            except ValueError:
                pass
        self.refresh()

    def undo(self) -> None:
        self._history("undo")

    def redo(self) -> None:
        self._history("redo")

    def _history(self, which: str) -> None:
        """The panel's Undo / Redo: the window's stack (one for the whole window) when its next
        command is a pair change; a landmark edit there is left to Edit > Undo (this panel's
        Undo had taken back an annotation of the Landmarks step)."""
        stack = self.window.undo_stack
        if not isinstance(stack.next_command(which), ChangePairs):
            text = stack.next_text(which)
            self.window.statusBar().showMessage(
                f"No pair change to {which}" + (f": the last is '{text}' (Edit > {which.title()})" if text else ""),
                5000)
            return
        stack.undo() if which == "undo" else stack.redo()

    def _save(self, message: str) -> None:
        fn = save_pairs
        try:
            if fn is not None:
                fn(self.project, self.pairs)  # a small atomic JSON write
                self.window.watcher.mark_own()  # the editor's own save, not another program's
        except AamError as e:
            show_error(self.window, e)
            return
        self.window.statusBar().showMessage(message + " (saved)", 4000)
        self._fill_pairs()
        self._update_buttons()
        self.window.refresh_status()  # the pair count: Train's needs

    def auto_choose(self) -> None:
        fn = auto_accept
        if fn is None:
            return
        n = self.n_spin.value()
        self.auto_button.setEnabled(False)
        self.job.run(fn, self.project, max_pairs=n, label=f"Choosing {n} pairs automatically",
                     on_result=self._auto_done)
        self.job.finished.connect(self._job_finished)

    def _auto_done(self, result) -> None:
        """Bring the automatic choice into the pairs on screen as ONE undoable step."""
        new = {p.source: p for p in result}
        old = self._snapshot()
        changes = [(s, old.get(s), new.get(s)) for s in sorted(set(old) | set(new))]
        n = sum(p.how == "auto" for p in new.values())
        self._change(changes, f"Choose {n} pairs automatically")
        self.refresh()

    # ================================================================ keys
    def keyPressEvent(self, event) -> None:
        k = event.key()
        mods = event.modifiers()
        if self.cands is None:
            super().keyPressEvent(event)
            return
        K = self.k_spin.value()
        # Undo / redo are the window's actions; these catch the keys when the shortcut map
        # does not (e.g. the window is not the active one), with the same meaning.
        ctrl_shift = Qt.KeyboardModifier.ControlModifier | Qt.KeyboardModifier.ShiftModifier
        if event.matches(QKeySequence.StandardKey.Undo):
            self.window.undo_stack.undo()
        elif event.matches(QKeySequence.StandardKey.Redo) or (k == Qt.Key.Key_Z and mods == ctrl_shift):
            self.window.undo_stack.redo()
        elif k in (Qt.Key.Key_Return, Qt.Key.Key_Enter):
            self.accept_slot(self.selected)
        elif k == Qt.Key.Key_S and not mods:
            self.skip()
        elif k == Qt.Key.Key_Right:
            self.goto_row(self.row + (10 if mods & Qt.KeyboardModifier.ShiftModifier else 1))
        elif k == Qt.Key.Key_Left:
            self.goto_row(self.row - (10 if mods & Qt.KeyboardModifier.ShiftModifier else 1))
        elif k == Qt.Key.Key_Down:
            self.selected = min(self.selected + 1, K - 1)
            self.refresh()
        elif k == Qt.Key.Key_Up:
            self.selected = max(self.selected - 1, 0)
            self.refresh()
        elif Qt.Key.Key_1 <= k <= Qt.Key.Key_9 and k - Qt.Key.Key_1 < K:
            self.selected = k - Qt.Key.Key_1
            self.refresh()
        elif k in (Qt.Key.Key_Delete, Qt.Key.Key_Backspace):
            self.remove_current_pair()
        else:
            super().keyPressEvent(event)

    def _pair_clicked(self, item) -> None:
        src = item.data(Qt.ItemDataRole.UserRole)
        if self.ssim is not None and src is not None:
            try:
                self.goto_row(self.ssim.source_ids.index(tuple(src)))
            except ValueError:
                pass
        self.setFocus()

    # ================================================================ display
    def _update_buttons(self) -> None:
        have = self.ssim is not None
        busy = self.job.busy
        ok = self.project is not None and not busy and self._blocker is None
        self.compute_button.setEnabled(ok)
        self.auto_button.setEnabled(ok)
        tip = f"Not yet: {self._blocker}" if self._blocker else ""
        self.compute_button.setToolTip(tip or "SSIM of every source EI against every target EI (cached)")
        self.auto_button.setToolTip(tip or "Pairs that cover the range of expressions; replaces earlier "
                                           "automatic pairs, keeps yours")
        stack = self.window.undo_stack
        for button, which, key in ((self.undo_button, "undo", "Ctrl+Z"), (self.redo_button, "redo", "Ctrl+Shift+Z")):
            mine = isinstance(stack.next_command(which), ChangePairs)
            text = stack.next_text(which)
            button.setEnabled(self.pairs is not None and mine)
            button.setToolTip(f"{which.title()} {text} ({key})" if mine else
                              f"The next change to {which} is not a pair's ({text}): Edit > {which.title()} ({key})"
                              if text else f"No pair change to {which}")
        self.remove_button.setEnabled(self.pairs is not None and len(self.pairs) > 0)
        self.clear_button.setEnabled(self.pairs is not None and len(self.pairs) > 0)
        for w in (self.delta_slider, self.row_slider, self.prev_button, self.skip_button, self.k_spin):
            w.setEnabled(have)

    def refresh(self) -> None:
        self._update_buttons()
        pr = self.project
        if self.ssim is None or self.cands is None or pr is None:
            for c in self.cards:
                c.target = None
                c.head.setText("")
                c.score.setText("")
                c.image.set_image(None)
                c.ei.set_image(None)
                c.set_state(False, False)
            self.source_title.setText("Source frame")
            self.cand_title.setText("Target candidates")
            self.source_info.setText("")
            self.source_info.setToolTip("")
            self.source_ei.set_image(None)
            self._show_counts()  # no candidates: no counts and no δ (not another project's)
            self._fill_pairs()
            return
        r = self.row
        fid = tuple(self.ssim.source_ids[r])
        n = len(self.ssim.source_ids)
        pair = self.pairs.get(fid) if self.pairs is not None else None
        # The frame first: an elided title had kept the subject's name and cut the frame id.
        self.source_title.setText(f"Source  {frame_id_text(fid)}  ({pr.source})")
        k = self._ei_row["source"].get(fid)
        self.source_ei.set_image(self.source_data.images[k] if k is not None else None)
        count = int(self.cands.counts[r])
        # Short lines: beside the EI the column is ~100 px wide, and the long ones wrapped to
        # seven lines that made the step scroll on a maximised 1024x700 window (the frame's
        # id is in the title above).
        lines = [f"frame {r + 1} of {n}", f"{count} candidate{'' if count == 1 else 's'}"]
        if pair is not None:
            lines.append(f"<b style='color:#34c759'>paired: {frame_id_text(pair.target)}</b>")
        else:
            lines.append("not paired yet")
        self.source_info.setText("<br>".join(lines))
        self.source_info.setToolTip(
            f"{frame_id_text(fid)}: training frame {r + 1} of {n}; {count} candidate(s) with SSIM ≥ "
            f"{self.cands.delta:.3f}; " + (f"paired with {frame_id_text(pair.target)} ({pair.how}"
                                           + (f", SSIM {pair.ssim:.3f}" if pair.ssim is not None else "") + ")"
                                           if pair is not None else "not paired yet"))
        self.prev_button.setEnabled(r > 0)

        K = self.k_spin.value()
        shown = 0
        for s, card in enumerate(self.cards[:K]):
            j = int(self.cands.indices[r][s]) if s < self.cands.indices.shape[1] else -1
            if j < 0:
                card.target = None
                card.setVisible(False)
                continue
            card.setVisible(True)
            shown += 1
            tid = tuple(self.cands.target_ids[j])
            card.target = tid
            card.head.setText(f"{s + 1}   {frame_id_text(tid)}")
            card.score.setText(f"{float(self.cands.scores[r][s]):.3f}")
            card.image.set_image(self._thumb(pr.target, tid))
            kt = self._ei_row["target"].get(tid)
            card.ei.set_image(self.target_data.images[kt] if kt is not None else None)
            card.set_state(selected=(s == self.selected), accepted=(pair is not None and pair.target == tid))
        self.cand_title.setText(
            f"Target candidates  ({pr.target}, top {min(count, K)} of {count}, SSIM ≥ {self.cands.delta:.3f})")
        self.none_label.setVisible(shown == 0)
        self.none_label.setText("No target frame reaches δ for this frame: lower δ, or skip (S)")
        if self.pair_list.count() != (len(self.pairs) if self.pairs is not None else 0):
            self._fill_pairs()

    def _fill_pairs(self) -> None:
        self.pair_list.clear()
        self.pairs_count.setStyleSheet("")
        if self.pairs is None or self.project is None:
            self.pairs_title.setText("Pairs")
            self.pairs_count.clear()
            self.pairs_count.setToolTip("")
            return
        pr = self.project
        n_auto = sum(p.how == "auto" for p in self.pairs)
        count = f"{len(self.pairs) - n_auto} yours, {n_auto} automatic"
        tip = f"{len(self.pairs)} accepted pairs: {len(self.pairs) - n_auto} by you, {n_auto} automatic"
        warned = pair_warnings(pr, self.pairs)
        if warned:  # one line here; what it means and what to do in the tooltip
            target, k, n, _ = busiest_target(self.pairs)
            count += f"  ·  \u26a0 {k / n:.0%} on {frame_id_text(target)}"
            self.pairs_count.setStyleSheet("color: #ff9f0a;")
            tip += "\n\n" + warned[0]
        # The title carries the warning too: on a narrow window the count line beside it is
        # elided away (a GUI review saw only an orange "..." at 1024x700).
        self.pairs_title.setText(f"Pairs: {len(self.pairs)}" + ("  \u26a0" if warned else ""))
        self.pairs_title.setStyleSheet(TITLE + ("color: #ff9f0a;" if warned else ""))
        self.pairs_title.setToolTip(tip)
        self.pairs_count.setText(count)
        self.pairs_count.setToolTip(warned[0] if warned else "")  # after setText, which sets it
        blank = QPixmap(2 * 64 + 4, 64)
        blank.fill(Qt.GlobalColor.black)
        for p in self.pairs:
            icon = self._icons.get((p.source, p.target))
            if icon is None:
                a, b = self._thumb(pr.source, p.source), self._thumb(pr.target, p.target)
                if a is not None and b is not None:
                    sm = Qt.TransformationMode.SmoothTransformation
                    icon = QIcon(QPixmap.fromImage(side_by_side(a.scaledToHeight(64, sm), b.scaledToHeight(64, sm))))
                    self._icons[(p.source, p.target)] = icon  # the list is refilled after every change
                else:
                    icon = QIcon(blank)
            score = f" {p.ssim:.2f}" if p.ssim is not None else ""
            item = QListWidgetItem(icon, f"{frame_id_text(p.source)} → {frame_id_text(p.target)}\n"
                                         f"{p.how}{' ·' + score if score else ''}")
            item.setData(Qt.ItemDataRole.UserRole, p.source)
            item.setToolTip(f"{pr.source} {frame_id_text(p.source)}  →  {pr.target} {frame_id_text(p.target)}"
                            f"  ({p.how}{', SSIM ' + format(p.ssim, '.3f') if p.ssim is not None else ''})")
            self.pair_list.addItem(item)
