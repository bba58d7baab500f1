"""Step: preview a transfer, source | result side by side, with its temporal dynamics (Fig. 8b).

Choose a source clip (seen or unseen), a target scene and a method.  The frames
come from ``pipeline.transfer_frames``, produced on a worker thread and cached
per (clip, scene, method), so scrubbing back is instant and switching back to a
method already seen costs nothing.  Play / pause (Space) runs at the clip's fps;
the slider (or ←/→) scrubs.  Below, ``pipeline.dynamics`` draws eye opening,
lip opening, chin-to-nose and mouth width of source and result with a cursor on the frame
shown.  "Export..." opens the export dialog.
"""

from __future__ import annotations

from collections import OrderedDict

import numpy as np
import pyqtgraph as pg
from PySide6.QtCore import QSize, Qt, QTimer
from PySide6.QtWidgets import (
    QComboBox,
    QHBoxLayout,
    QLabel,
    QPushButton,
    QSpinBox,
    QVBoxLayout,
    QWidget,
)

from aamcore.errors import AamError
from aamcore.steps.mappings import stale_mapping_text
from aamcore.steps.transfer import (
    dynamics,
    expression_coverage,
    eye_opening_for,
    outline_warnings,
    transfer_frames,
    transfer_methods,
)
from curator_gui.errors import gui_terms, show_error
from curator_gui.model.readiness import lost_note, preview_blocker
from curator_gui.steps.base import StepWidget, reset_job
from curator_gui.widgets.audio import ClipAudio
from curator_gui.widgets.elided_label import ElidedLabel
from curator_gui.widgets.export_dialog import EYE_OPENING_LABELS, ExportDialog
from curator_gui.widgets.tools import (
    MUTED,
    TITLE,
    Background,
    FrameSlider,
    ImageView,
    JobBar,
    _guard,
    display_copy,
    with_points,
)

METHODS = ("theobald", "ridge", "sparse", "gp")
#: Notes under the Preview's controls at most (the rest are counted and in the tooltip).
MAX_NOTES = 2
#: Plot titles are small: four plots with their r must fit side by side at 1024 px.
TITLE_SIZE = "9pt"
SIGNALS = (("eye", "eye opening"), ("lip", "lip opening"), ("chin", "chin to nose"), ("width", "mouth width"))
#: The plots' titles while a second method is compared (two r's to show).
SHORT_LABELS = {"eye": "eyes", "lip": "lips", "chin": "chin", "width": "width"}
#: Transfers kept in memory (each is 2 x n_frames images).
CACHE_CLIPS = 4
#: Frames are kept for display at most this many pixels on their long side: a 1080x1920
#: clip's 250 source and result frames would take 3.1 GB at full size, 0.8 GB at 960 px
#: (the views are about 500 px wide at the default window size; the export is full size).
DISPLAY_SIDE = 960
SCENE_CLIP = -1  # the "frame" spin box value meaning "play the scene clip" (not hold one frame)
#: The compared method's curves (Preview: side by side with ...).
COMPARE_COLOUR = "#64d2ff"


def _correlations(dyn) -> dict:
    """The r per signal of a ``dynamics`` result (``width_r`` beside its ``r``)."""
    return {**(dyn.get("r", {}) or {}), "width_r": dyn.get("width_r")}


class _Plots(pg.GraphicsLayoutWidget):
    """The dynamics plots, asking for little height.

    The step's wrapped notes make its layout height-for-width; the scroll area then
    sizes the step to its *preferred* height, and pyqtgraph's default preferred size
    (tall) would make a scroll bar appear at any window size.
    """

    def sizeHint(self):
        return QSize(400, 160)


class PreviewStep(StepWidget):
    """Play a transfer and compare methods on the same clip."""

    key = "export"  # the window's settings and tests know this step as "export" (preview and export)
    title = "Preview and export"
    summary = "Play a source clip transferred onto the target; compare methods; export the video."
    uses_frame_strip = False

    def __init__(self, window, parent=None):
        super().__init__(window, parent)
        self.setFocusPolicy(Qt.FocusPolicy.StrongFocus)
        self.project = None
        self.bg = Background(self)
        # (clip, onto, method) -> {index: (src QImage, result QImage, src_pts, res_pts)}
        self.cache: OrderedDict = OrderedDict()
        self.complete: set = set()
        self._stamps: dict = {}  # selection -> mtime of its mapping file when produced
        self.index = 0
        self.n_frames = 0
        self.fps = 25.0
        self._producing = None
        self._producing_frames = None  # the frames dict of the running job (see _produce)
        self.timer = QTimer(self)
        self.timer.timeout.connect(self._tick)

        lay = QVBoxLayout(self)
        lay.setContentsMargins(12, 10, 12, 10)
        top = QHBoxLayout()
        t = QLabel("Preview")
        t.setStyleSheet("font-size: 18px; font-weight: 600;")
        top.addWidget(t)
        top.addSpacing(8)
        top.addWidget(QLabel("Clip"))
        self.clip_box = QComboBox()
        self.clip_box.setMinimumWidth(110)
        top.addWidget(self.clip_box)
        top.addWidget(QLabel("onto"))
        self.onto_box = QComboBox()
        self.onto_box.setMinimumWidth(80)
        top.addWidget(self.onto_box)
        self.onto_frame = QSpinBox()
        self.onto_frame.setRange(SCENE_CLIP, 100000)
        self.onto_frame.setSpecialValueText("whole clip")
        self.onto_frame.setValue(SCENE_CLIP)
        self.onto_frame.setToolTip("Hold one frame of the target scene (TARGET_CLIP:INDEX) or play the whole clip")
        top.addWidget(self.onto_frame)
        top.addStretch(1)
        self.export_button = QPushButton("Export...")
        self.export_button.clicked.connect(self.open_export)
        top.addWidget(self.export_button)
        lay.addLayout(top)
        # The methods on a row of their own: with the comparison, one row would not fit 1024 pixels.
        mrow = QHBoxLayout()
        mrow.addWidget(QLabel("Method"))
        self.method_box = QComboBox()
        self.method_box.setMinimumWidth(80)
        mrow.addWidget(self.method_box)
        mrow.addWidget(QLabel("side by side with"))
        self.compare_box = QComboBox()
        self.compare_box.setMinimumWidth(80)
        self.compare_box.setToolTip("Show a second method side by side with the first")
        mrow.addWidget(self.compare_box)
        mrow.addWidget(QLabel("eyes"))
        # The project's eye_opening setting: the preview, the export, batch and the CLI use it.
        self.eyes_box = QComboBox()
        for value, label in EYE_OPENING_LABELS.items():
            self.eyes_box.addItem(label, value)
        self.eyes_box.setToolTip(
            "as mapped: the eyes the learnt maps give. follow the source: the result's eyes open and close\n"
            "as the source's do (each relative to its own mean), for blinks the pairs do not carry.\n"
            "A project setting (eye_opening): the export, batch jobs and 'aamcore transfer' use it too.")
        mrow.addWidget(self.eyes_box)
        mrow.addStretch(1)
        lay.addLayout(mrow)
        # One line per note, each elided where it does not fit (the whole text in the tooltip):
        # two wrapped notes took five lines and pushed the plots below a 1024x700 window.
        self.missing = ElidedLabel()
        self.missing.setStyleSheet("color: #ff9f0a;")
        self.missing.hide()
        lay.addWidget(self.missing)

        views = QHBoxLayout()
        col_s, col_r = QVBoxLayout(), QVBoxLayout()
        # Titles name the subjects and clips: elided ("…") where they do not fit, not cut
        # or drawn into the next column.
        self.source_title = ElidedLabel("Source")
        self.result_title = ElidedLabel("Result")
        for lab in (self.source_title, self.result_title):
            lab.setStyleSheet(TITLE)
        self.source_view = ImageView("", QSize(200, 160))
        self.result_view = ImageView("Choose a clip", QSize(200, 160))
        col_s.addWidget(self.source_title)
        col_s.addWidget(self.source_view, 1)
        col_r.addWidget(self.result_title)
        col_r.addWidget(self.result_view, 1)
        # A second method next to the first (Compare): the same clip and scene, frame for frame.
        self.compare_col = QWidget()
        col_c = QVBoxLayout(self.compare_col)
        col_c.setContentsMargins(0, 0, 0, 0)
        self.compare_title = ElidedLabel("Compared")
        self.compare_title.setStyleSheet(TITLE)
        self.compare_view = ImageView("Choose a method to compare", QSize(200, 160))
        col_c.addWidget(self.compare_title)
        col_c.addWidget(self.compare_view, 1)
        self.compare_col.hide()
        views.addLayout(col_s, 1)
        views.addLayout(col_r, 1)
        views.addWidget(self.compare_col, 1)
        lay.addLayout(views, 3)

        transport = QHBoxLayout()
        self.play_button = QPushButton("▶ Play")
        self.play_button.setMinimumWidth(84)
        self.play_button.setToolTip("Play / pause (Space)")
        self.play_button.clicked.connect(self.toggle_play)
        self.slider = FrameSlider()
        self.slider.valueChanged.connect(self.show_frame)
        self.slider.sliderMoved.connect(lambda v: self.audio.seek(v / self.fps if self.fps else 0.0))
        self.frame_label = QLabel("-")
        # A fixed width: the line changes every frame, and must neither push the step wider nor vanish.
        self.frame_label.setFixedWidth(330)
        self.overlay_box = QComboBox()
        self.overlay_box.addItems(["no landmarks", "landmarks"])
        transport.addWidget(self.play_button)
        transport.addWidget(self.slider, 1)
        transport.addWidget(self.frame_label)
        mrow.addWidget(self.overlay_box)
        lay.addLayout(transport)
        self.audio = ClipAudio(self)
        # Beside the plots' key, elided (its row had been one more line under the views).
        self.sound_note = ElidedLabel(self.audio.note)
        self.sound_note.setStyleSheet(MUTED + "font-size: 11px;")
        self.sound_note.setAlignment(Qt.AlignmentFlag.AlignRight | Qt.AlignmentFlag.AlignVCenter)
        self.sound_note.setVisible(bool(self.audio.note))
        self.job = JobBar()
        # Its height is kept while idle: the views must not jump when a transfer starts (issue 14).
        self.job.setFixedHeight(max(self.job.cancel_button.sizeHint().height(), 22))
        lay.addWidget(self.job)

        self.plots = _Plots()
        self.plots.setBackground("#1c1c1e")
        self.plots.setMinimumHeight(140)
        self.curves, self.cursors, self.plot_items, self.compare_curves = {}, {}, {}, {}
        self._r: dict = {}  # the shown method's r per signal (the dynamics' "r"), for the titles
        self._rc: dict = {}  # the compared method's
        for c, (sig, label) in enumerate(SIGNALS):
            p = self.plots.addPlot(row=0, col=c)
            p.setTitle(label, size=TITLE_SIZE)
            p.showGrid(x=True, y=True, alpha=0.2)
            p.setLabel("bottom", "frame")
            # A fixed width: sized by its tick labels ("0.6" or "0.625", as the data came) the
            # four plots were a few pixels wider than the view now and then.
            p.getAxis("left").setWidth(32)
            p.hideButtons()
            src = p.plot(pen=pg.mkPen("#d1d1d6", width=1.5), name="source")
            res = p.plot(pen=pg.mkPen("#ff9f0a", width=1.5), name="result")
            # The compared method's result (side by side with ...), dashed.
            self.compare_curves[sig] = p.plot(pen=pg.mkPen(COMPARE_COLOUR, width=1.3, style=Qt.PenStyle.DashLine),
                                              name="compared")
            cur = pg.InfiniteLine(pos=0, angle=90, pen=pg.mkPen("#0a84ff", width=1.5))
            p.addItem(cur)
            self.curves[sig] = (src, res)
            self.cursors[sig] = cur
            self.plot_items[sig] = p
        # One short line (the long one wrapped to two at 1024 px), the units in its tooltip.
        key = self.key_label = QLabel()
        key.setToolTip("Temporal dynamics of the similarity-normalised shape, in outer-eye-corner units; "
                       "r is the Pearson correlation of the result's signal with the source's")
        key.setStyleSheet(MUTED + "font-size: 11px;")
        self._show_key(None)
        key_row = QHBoxLayout()
        key_row.addWidget(key)
        key_row.addWidget(self.sound_note, 1)
        lay.addLayout(key_row)
        lay.addWidget(self.plots, 2)

        self.clip_box.currentIndexChanged.connect(lambda _: self.selection_changed())
        self.onto_box.currentIndexChanged.connect(lambda _: self.selection_changed())
        self.onto_frame.valueChanged.connect(lambda _: self.selection_changed())
        self.method_box.currentIndexChanged.connect(lambda _: self.selection_changed())
        self.compare_box.currentIndexChanged.connect(lambda _: self.selection_changed())
        self.compare_box.currentIndexChanged.connect(lambda _: self._load_compared_dynamics())
        self.method_box.currentIndexChanged.connect(lambda _: self._offer_compared())
        self.overlay_box.currentIndexChanged.connect(lambda _: self.show_frame(self.index))
        self.eyes_box.currentIndexChanged.connect(lambda _: self.set_eye_opening(self.eyes_box.currentData()))
        self._filling = False
        self._coverage = None  # (clip, status, warnings) of expression_coverage
        self._outline: list = []  # outline_warnings of the dynamics shown
        self._dyn_onto = None

    # ---------------------------------------------------------------- hooks
    def project_changed(self, project, session) -> None:
        self.stop()
        self.bg.forget()
        reset_job(self.job)
        self.project = project
        self.cache.clear()
        self.complete.clear()
        self._stamps.clear()
        # Everything drawn from the old project goes: titles, frame line, plots, notes.
        self.index, self.n_frames, self._shown, self._producing, self._dynamics_after = 0, 0, None, None, None
        self._producing_frames = None
        self.source_title.setText("Source")
        self.result_title.setText("Result")
        self.frame_label.setText("-")
        self.slider.blockSignals(True)
        self.slider.setRange(0, 0)
        self.slider.blockSignals(False)
        self._transport()
        self.missing.clear()
        self.missing.hide()
        self._coverage = None
        self.result_view.set_placeholder("Choose a clip")
        self._clear_dynamics()
        self._filling = True
        self.clip_box.clear()
        self.onto_box.clear()
        self.method_box.clear()
        self.compare_box.clear()
        self.compare_col.hide()
        self.compare_view.set_image(None)
        self.audio.set_clip(None)
        if project is not None:
            self._fill_clips()
            for c in sorted(project.clip_names(project.target)):
                self.onto_box.addItem(c, c)
        self._sync_eyes()
        self._filling = False
        self.refresh_methods()
        self.source_view.set_image(None)
        self.result_view.set_image(None)
        for s, _ in SIGNALS:
            for curve in self.curves[s]:
                curve.setData([], [])

    def activated(self) -> None:
        if self.project is None:
            return
        self._sync_eyes()  # another program may have changed the setting
        self.refresh_methods()
        self._show_needs()
        self._drop_stale()
        if self._producing is None and self.selection() not in self.cache:
            self.selection_changed()
        self.setFocus(Qt.FocusReason.OtherFocusReason)

    def deactivated(self) -> None:
        self.stop()

    # ---------------------------------------------------------------- what the preview needs
    def blocker(self):
        """Why the chosen clip and scene cannot be previewed or exported yet (GUI terms), or None."""
        status = self.window.status
        if self.project is None or status is None:
            return None
        sel = self.selection()
        clip = sel[0] if sel else self.clip_box.currentData()
        scene = (sel[1] if sel else (self.onto_box.currentData() or "")).split(":")[0] or None
        return preview_blocker(status, clip, scene)

    def _show_needs(self) -> None:
        why = self.blocker()
        status = self.window.status
        notes = []
        if why is None and status is not None:
            sel = self.selection()
            if sel is not None:
                pr = self.project
                notes = [n for n in (lost_note(status, pr.source, sel[0]),
                                     lost_note(status, pr.target, sel[1].split(":")[0])) if n]
        method = self.method_box.currentData()
        if why is None and status is not None and method in status.stale_mappings:  # known: not checked again
            stale = stale_mapping_text(method)
            notes.insert(0, gui_terms(stale[0].upper() + stale[1:]))
        lines = [t for t in (("Needs: " + why) if why else "", *notes, *self._coverage_notes(), *self._outline) if t]
        # At most MAX_NOTES notes on screen (one a line), the rest counted, all in the tooltip:
        # four wrapped notes took six lines and pushed the plots below a 1024x700 window.
        shown = lines if len(lines) <= MAX_NOTES else [
            *lines[:MAX_NOTES - 1], f"(+{len(lines) - MAX_NOTES + 1} more notes: hover here to read them all)"]
        self.missing.setText("\n".join(shown))
        self.missing.setToolTip("\n\n".join(lines))  # each note whole (the lines are elided)
        self.missing.setVisible(bool(lines))
        self.export_button.setEnabled(why is None)
        self.export_button.setToolTip(f"Not yet: {why}" if why else "Export the transfer as a video with sound")

    def _coverage_notes(self) -> list:
        """The library's warnings when the target's annotated frames show little of what the
        chosen source clip does (a mouth that never opens): recomputed when the step is on
        screen and the clip or the project's status (a new object after every change)
        changed, else the last ones."""
        pr, clip, status = self.project, self.clip_box.currentData(), self.window.status
        last = self._coverage
        if pr is None or clip is None:
            return []
        if self.window.current_step() is not self or (last and last[0] == clip and last[1] is status):
            return last[2] if last and last[0] == clip else []
        # The status object itself is kept (not its id, which a new one could reuse).
        self._coverage = (clip, status, expression_coverage(pr, clip)["warnings"])
        return self._coverage[2]

    def _clip_items(self) -> list:
        pr = self.project
        unseen = set(pr.unseen_clips(pr.source))
        # Unseen clips first: they are the honest test of a mapping.
        return [(f"{c}  (unseen)" if c in unseen else c, c)
                for c in sorted(pr.clip_names(pr.source), key=lambda c: (c not in unseen, c))]

    def _fill_clips(self) -> None:
        """The source clips, unseen first; refilled when annotations change which clips are unseen."""
        items = self._clip_items()
        if [(self.clip_box.itemText(i), self.clip_box.itemData(i)) for i in range(self.clip_box.count())] == items:
            return
        was_filling, self._filling = self._filling, True
        current = self.clip_box.currentData()
        self.clip_box.clear()
        for text, c in items:
            self.clip_box.addItem(text, c)
        if current is not None and self.cache:  # a clip on screen stays chosen
            self.clip_box.setCurrentIndex(max(self.clip_box.findData(current), 0))
        self._filling = was_filling

    def status_changed(self, status) -> None:
        if self.project is None:
            return
        self._fill_clips()  # annotations change which clips are unseen
        self.refresh_methods()
        self._sync_eyes()  # another program may have changed the setting ...
        self._drop_stale()  # ... and with it what the cached frames show
        self._show_needs()
        if self.window.current_step() is self and self._producing is None and self.selection() not in self.cache:
            self.selection_changed()

    def _lost(self, subject, clip, index) -> bool:
        """Whether the tracker lost frame ``index`` of a clip (shown under the images)."""
        s = self.window.session
        t = s.store.track(subject, clip) if s is not None else None
        return t is not None and 0 <= index < len(t.lost) and bool(t.lost[index])

    def _inputs_stamp(self, method):
        """What a produced transfer depends on beyond its selection: the mapping file's
        time and the eyes the method makes (the project's eye_opening setting)."""
        path = self.project.mapping_path(method)
        return path.stat().st_mtime_ns if path.exists() else None, eye_opening_for(self.project, method)

    def _sync_eyes(self) -> None:
        """Show the project's eye_opening setting (without acting on it)."""
        value = self.project.settings.get("eye_opening", "mapped") if self.project is not None else "mapped"
        self.eyes_box.blockSignals(True)
        self.eyes_box.setCurrentIndex(max(self.eyes_box.findData(value), 0))
        self.eyes_box.setEnabled(self.project is not None)
        self.eyes_box.blockSignals(False)

    def set_eye_opening(self, value) -> None:
        """Save the project's eye_opening setting and preview with it."""
        if self.project is None or value == self.project.settings.get("eye_opening", "mapped"):
            return
        try:
            self.project.set_setting("eye_opening", value)
        except (AamError, OSError) as e:  # a locked project, a full disk: nothing changed
            show_error(self.window, e)
            self._sync_eyes()
            return
        self._drop_stale()
        self.selection_changed()

    def _drop_stale(self) -> None:
        """Forget transfers made with a mapping retrained since (Train step) or another
        eye setting; a job still making one is stopped (its frames would be stale)."""
        for sel in list(self.cache):
            if self._stamps.get(sel) != self._inputs_stamp(sel[2]):
                if self.cache[sel] is self._producing_frames and self.job.busy:
                    self.job.cancel()
                self.cache.pop(sel, None)
                self.complete.discard(sel)
                self._stamps.pop(sel, None)

    def refresh_methods(self) -> None:
        if self.project is None:
            return
        have = transfer_methods(self.project)
        current = self.method_box.currentData()
        if [self.method_box.itemData(i) for i in range(self.method_box.count())] == have:
            return
        self._filling = True
        compared = self.compare_box.currentData()
        self.compare_box.clear()
        self.compare_box.addItem("nothing", None)
        for m in have:
            self.compare_box.addItem(m, m)
        if compared in have:
            self.compare_box.setCurrentIndex(have.index(compared) + 1)
        self.method_box.clear()
        for m in have:
            self.method_box.addItem(m, m)
        default = self.project.settings.get("default_method", "sparse")
        pick = current if current in have else (default if default in have else (have[0] if have else None))
        if pick is not None:
            self.method_box.setCurrentIndex(have.index(pick))
        self._filling = False
        self._offer_compared()

    def _offer_compared(self) -> None:
        """The compare list offers every trained method but the one shown (sparse beside
        sparse compared nothing); a comparison with the method now shown is dropped."""
        shown = self.method_box.currentData()
        model = self.compare_box.model()
        for i in range(1, self.compare_box.count()):
            model.item(i).setEnabled(self.compare_box.itemData(i) != shown)
        if self.compare_box.currentData() is not None and self.compare_box.currentData() == shown:
            self.compare_box.setCurrentIndex(0)

    # ---------------------------------------------------------------- selection and production
    def selection(self):
        clip, onto_clip = self.clip_box.currentData(), self.onto_box.currentData()
        method = self.method_box.currentData()
        if clip is None or onto_clip is None or method is None:
            return None
        f = self.onto_frame.value()
        onto = onto_clip if f == SCENE_CLIP else f"{onto_clip}:{f}"
        return clip, onto, method

    def compare_selection(self):
        """``(clip, onto, method)`` of the compared method, or None (no comparison, or the same method)."""
        sel, m = self.selection(), self.compare_box.currentData()
        if sel is None or m is None or m == sel[2]:
            return None
        return sel[0], sel[1], m

    def _produce_compared(self) -> None:
        """Produce the compared method's frames once the first method's are done (one job at a time)."""
        comp = self.compare_selection()
        if comp is not None and comp not in self.cache and not self.job.busy and self.blocker() is None:
            self._produce(comp)

    def selection_changed(self) -> None:
        if self._filling or self.project is None:
            return
        sel = self.selection()
        self._show_needs()
        why = self.blocker()
        if sel is None or why:
            # The reason is the Needs line above; the view says where to look (a long line would overflow it).
            self.result_view.set_placeholder("Not ready yet: see the Needs line above" if why else "Choose a clip")
            self.result_view.set_image(None)
            self.source_view.set_image(None)
            self.stop()
            self.n_frames = 0  # nothing shown: nothing to play or scrub
            self._transport()
            self._update_label()
            return
        clip = sel[0]
        info = self.project.clip(self.project.source, clip)
        self.n_frames, self.fps = int(info.n_frames), float(info.fps or 25.0)
        self.timer.setInterval(max(1, int(round(1000.0 / self.fps))))
        self.slider.blockSignals(True)
        self.slider.setRange(0, self.n_frames - 1)
        self.index = min(self.index, self.n_frames - 1)
        self.slider.setValue(self.index)
        self.slider.blockSignals(False)
        self._transport()
        self.source_title.setText(f"Source  {self.project.source}  {clip}")
        self.result_title.setText(f"Result  {self.project.target}  onto {sel[1]}  ({sel[2]})")
        comp = self.compare_selection()
        self.compare_col.setVisible(comp is not None)
        if comp is not None:
            self.compare_title.setText(f"Compared  ({comp[2]})")
            self.compare_view.set_image(None)
        self._set_audio(clip)
        if sel not in self.cache:
            self._produce(sel)
        else:
            self.cache.move_to_end(sel)
            if sel in self.complete and self.job.busy and self._producing != comp:
                self.job.cancel()
            if sel in self.complete:
                self._produce_compared()
        pr = self.project
        scene = sel[1].split(":")[0]
        if pr.track_path(pr.source, clip).exists() and pr.track_path(pr.target, scene).exists():
            self._load_dynamics(sel)
        else:
            # The transfer tracks the clip first; the dynamics wait for that track rather
            # than fit the same clip a second time in parallel.
            self._clear_dynamics()
            self._dynamics_after = sel
        self.show_frame(self.index)

    def _produce(self, sel) -> None:
        fn = transfer_frames
        frames: dict = {}
        self.cache[sel] = frames
        # A job's frames are known by this dict: an earlier job of the same selection
        # (superseded, e.g. by a change of the eye setting) must neither mark these
        # complete nor drop them when it ends.
        self.complete.discard(sel)
        self._stamps[sel] = self._inputs_stamp(sel[2])
        while len(self.cache) > CACHE_CLIPS:
            old, _ = self.cache.popitem(last=False)
            self.complete.discard(old)
        pr, n = self.project, self.n_frames
        clip, onto, method = sel

        def work(progress):
            k = 0
            for tf in fn(pr, clip, onto=onto, method=method):
                # QImages are made here, off the UI thread: showing one is then just a pixmap.
                src, sp = display_copy(tf.source, tf.source_points, DISPLAY_SIDE)
                res, rp = display_copy(tf.result, tf.result_points, DISPLAY_SIDE)
                frames[int(tf.index)] = (src, res, sp, rp)
                k += 1
                progress(k, n)
            return sel

        self._producing, self._producing_frames = sel, frames
        w = self.job.run(work, label=f"Transferring {clip} ({method})",
                         on_result=lambda s, f=frames: self._produced(s, f))
        w.signals.progress.connect(_guard(lambda d, t, s=sel: self._progressed(s)))
        w.signals.finished.connect(_guard(lambda s=sel, f=frames: self._production_over(s, f)))

    _dynamics_after = None

    def _progressed(self, sel) -> None:
        if self._dynamics_after == sel and sel == self.selection():
            self._dynamics_after = None
            self._load_dynamics(sel)
        if sel == self.selection() and self.index in self.cache.get(sel, {}):
            if self.result_view.image() is None or self._shown != (sel, self.index):
                self.show_frame(self.index)
        if sel is not None and sel == self.compare_selection() and self.compare_view.image() is None:
            self.show_frame(self.index)
        self._update_label()

    def _produced(self, sel, frames) -> None:
        if self.cache.get(sel) is frames:  # not a dropped (stale) production's
            self.complete.add(sel)
        self._update_label()

    def _production_over(self, sel, frames) -> None:
        if self._producing_frames is not frames:
            return  # a superseded job: the one that replaced it is running
        self._producing = self._producing_frames = None
        if sel not in self.complete and self.cache.get(sel) is frames:
            self.cache.pop(sel, None)  # cancelled or failed: do not keep half a clip as if whole
        cur = self.selection()
        if cur is not None and cur not in self.cache and self.window.current_step() is self:
            self._produce(cur)
        elif cur is not None and self.window.current_step() is self:
            self._produce_compared()

    # ---------------------------------------------------------------- dynamics
    def _clear_dynamics(self) -> None:
        """Empty plots: no curves, no frame line and no numbers on the axes (they were the
        last clip's ranges: a new project showed another project's scales)."""
        self._outline = []
        self._r, self._rc = {}, {}
        for s, _ in SIGNALS:
            for curve in (*self.curves[s], self.compare_curves[s]):
                curve.setData([], [])
            self.cursors[s].hide()
            self._axis_values(s, False)
            self.plot_items[s].setTitle(dict(SIGNALS)[s], size=TITLE_SIZE)

    def _axis_values(self, signal: str, on: bool) -> None:
        for side in ("left", "bottom"):
            self.plot_items[signal].getAxis(side).setStyle(showValues=on)

    def _load_dynamics(self, sel) -> None:
        fn = dynamics
        self._clear_dynamics()
        if fn is None:
            return
        clip, onto, method = sel
        self._dyn_onto = onto
        self.bg.call("dynamics", fn, self.project, clip, method=method, onto=onto, on_result=self._show_dynamics)
        self._load_compared_dynamics()

    def _load_compared_dynamics(self) -> None:
        """The compared method's result curves (dashed), or none."""
        for s, _ in SIGNALS:
            self.compare_curves[s].setData([], [])
        comp = self.compare_selection()
        self._show_key(None if comp is None else comp[2])
        self._rc = {}
        self._titles()
        if comp is None or self.project is None or self.blocker() is not None:
            return
        pr, (clip, onto, method) = self.project, comp
        if not (pr.track_path(pr.source, clip).exists() and pr.track_path(pr.target, onto.split(":")[0]).exists()):
            return  # the first method's production tracks them; its dynamics come after
        self.bg.call("dynamics-compared", dynamics, pr, clip, method=method, onto=onto,
                     on_result=lambda dyn, c=comp: self._show_compared_dynamics(c, dyn))

    def _show_compared_dynamics(self, comp, dyn) -> None:
        if comp != self.compare_selection():
            return
        for s, _ in SIGNALS:
            res = np.asarray(dyn.get("result", {}).get(s, []), dtype=float)
            self.compare_curves[s].setData(np.arange(len(res)), res, connect="finite")
        self._rc = _correlations(dyn)
        self._titles()

    def _titles(self) -> None:
        """Each plot's title: its signal, the shown method's r, and the compared one's."""
        def value(r, s):
            v = r.get(s, r.get(f"{s}_r"))
            return v if isinstance(v, (int, float)) and np.isfinite(v) else None

        for s, label in SIGNALS:
            a, b = value(self._r, s), value(self._rc, s)
            if a is None:
                text = label
            elif b is None:
                text = f"{label}  r = {a:.2f}"
            else:  # no longer than one r's title: four plots must stay inside a 1000 px window
                text = f"{SHORT_LABELS[s]}  r = {a:.2f} / {b:.2f}"
            self.plot_items[s].setTitle(text, size=TITLE_SIZE)

    def _show_key(self, compared) -> None:
        extra = (f"   <span style='color:{COMPARE_COLOUR}'>┅ {compared}</span>" if compared else "")
        self.key_label.setText("Dynamics:  <span style='color:#d1d1d6'>━ source</span>   "
                               "<span style='color:#ff9f0a'>━ result</span>" + extra +
                               "   <span style='color:#0a84ff'>│ frame shown</span>   r: Pearson"
                               + (f" (shown / {compared})" if compared else ""))

    def _show_dynamics(self, dyn) -> None:
        r = _correlations(dyn)
        for s, _ in SIGNALS:
            src = np.asarray(dyn.get("source", {}).get(s, []), dtype=float)
            res = np.asarray(dyn.get("result", {}).get(s, []), dtype=float)
            a, b = self.curves[s]
            a.setData(np.arange(len(src)), src, connect="finite")
            b.setData(np.arange(len(res)), res, connect="finite")
            self.plot_items[s].enableAutoRange()
            self._axis_values(s, True)
            self.cursors[s].setValue(self.index)
            self.cursors[s].show()
        self._r = r
        self._titles()
        # A scene whose head turns away from the mapped face's pose: said under the step.
        if "outline" in dyn and self.project is not None:
            self._outline = outline_warnings(self.project, dyn, self._dyn_onto)
            self._show_needs()

    # ---------------------------------------------------------------- playback
    _shown = None

    def show_frame(self, i: int) -> None:
        if self.n_frames == 0:
            return
        i = max(0, min(int(i), self.n_frames - 1))
        self.index = i
        if self.slider.value() != i:
            self.slider.blockSignals(True)
            self.slider.setValue(i)
            self.slider.blockSignals(False)
        for s, _ in SIGNALS:
            self.cursors[s].setValue(i)
        sel = self.selection()
        f = self.cache.get(sel, {}).get(i) if sel is not None else None
        if f is not None:
            src, res, sp, rp = f
            if self.overlay_box.currentIndex() == 1:
                src, res = with_points(src, sp), with_points(res, rp, colour=pg.mkColor("#ff9f0a"))
            self.source_view.set_image(src)
            self.result_view.set_image(res)
            self._shown = (sel, i)
            comp = self.compare_selection()
            g = self.cache.get(comp, {}).get(i) if comp is not None else None
            if g is not None:
                cres = g[1] if self.overlay_box.currentIndex() != 1 else with_points(
                    g[1], g[3], colour=pg.mkColor("#ff9f0a"))
                self.compare_view.set_image(cres)
            elif comp is not None:
                self.compare_view.set_placeholder("Computing...")
        elif sel is not None:
            self.result_view.set_placeholder("Computing...")
        self._update_label()

    def _update_label(self) -> None:
        if self.n_frames == 0:  # no clip shown yet (a new project): no frame, no rate
            self.frame_label.setText("-")
            return
        sel = self.selection()
        have = len(self.cache.get(sel, {})) if sel is not None else 0
        lost, tip = [], ""
        t = self.index / self.fps if self.fps else 0
        txt = f"frame {self.index}/{max(self.n_frames - 1, 0)}  {t:.2f} s  {self.fps:g} fps"
        if sel is not None and sel not in self.complete and have < self.n_frames:
            txt += f"  ({have} ready)"
        if sel is not None and self.project is not None:
            pr = self.project
            scene, _, held = sel[1].partition(":")
            lost = [who for who, subject, clip, i in (("source", pr.source, sel[0], self.index),
                                                      ("scene", pr.target, scene, int(held) if held else self.index))
                    if self._lost(subject, clip, i)]
            if lost:
                # Short enough for the line's fixed width (it was cut to "lost by t" at 1280x800).
                txt += f"  ⚠ {'both' if len(lost) == 2 else lost[0]} lost"
                tip = (f"The tracker lost this {' and this '.join(lost)} frame: the result holds the last "
                       "well-tracked face (the target's mean face before the first) and a lost scene frame "
                       "is placed between its well-tracked neighbours")
        self.frame_label.setText(txt)
        self.frame_label.setToolTip(tip)

    def _transport(self) -> None:
        self.play_button.setEnabled(self.n_frames > 0)
        self.slider.setEnabled(self.n_frames > 0)

    def toggle_play(self) -> None:
        if self.n_frames == 0:
            return
        if self.timer.isActive():
            self.stop()
        else:
            if self.index >= self.n_frames - 1:
                self.show_frame(0)
            self.timer.start()
            self.audio.play_from(self.index / self.fps if self.fps else 0.0)
            self.play_button.setText("❚❚ Pause")

    def stop(self) -> None:
        self.timer.stop()
        self.audio.stop()
        self.play_button.setText("▶ Play")

    def _set_audio(self, clip) -> None:
        """The source clip's sound (what the result lip-syncs to)."""
        pr = self.project
        path = pr.clip_path(pr.source, clip) if clip is not None else None
        if path != self.audio.path:
            info = pr.clip(pr.source, clip) if clip is not None else None
            self.audio.set_clip(path, bool(getattr(info, "has_audio", True)))
        self.sound_note.setText(self.audio.note)
        self.sound_note.setVisible(bool(self.audio.note))

    @property
    def playing(self) -> bool:
        return self.timer.isActive()

    def _tick(self) -> None:
        # With sound, the sound is the clock (frames follow it); without, one frame per tick.
        t = self.audio.position()
        nxt = self.index + 1 if t is None else max(self.index, int(t * self.fps))
        if nxt >= self.n_frames:
            self.stop()
            return
        sel = self.selection()
        if sel is not None and nxt not in self.cache.get(sel, {}):
            return  # wait for the worker: never show a stale frame as the next one
        self.show_frame(nxt)

    def keyPressEvent(self, event) -> None:
        k = event.key()
        if k == Qt.Key.Key_Space:
            self.toggle_play()
        elif k == Qt.Key.Key_Right:
            self.show_frame(self.index + 1)
        elif k == Qt.Key.Key_Left:
            self.show_frame(self.index - 1)
        elif k == Qt.Key.Key_Home:
            self.show_frame(0)
        elif k == Qt.Key.Key_End:
            self.show_frame(self.n_frames - 1)
        else:
            super().keyPressEvent(event)

    # ---------------------------------------------------------------- export
    def open_export(self):
        self.stop()
        sel = self.selection()
        dlg = ExportDialog(self.project, self, clip=sel[0] if sel else None, onto=sel[1] if sel else None,
                           method=sel[2] if sel else None)
        self.export_dialog = dlg
        dlg.open()
        return dlg
