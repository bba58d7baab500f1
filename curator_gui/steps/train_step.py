"""Step: learn the mappings (METHOD.md §5) and measure them (§7; paper Fig. 5 and Fig. 7).

Choose the methods, train off the UI thread with progress and cancel
(``pipeline.train``), and read the leave-one-out RMSE of shape and texture per
method next to the mean predictor (``pipeline.evaluate_mappings``).  The
learnt matrices W_u, W_l, W_t of the chosen method are drawn as heatmaps
(pyqtgraph ``ImageItem`` with a colour bar), as the paper's Fig. 7.
"""

from __future__ import annotations

import numpy as np
import pyqtgraph as pg
from PySide6.QtCore import QSize, Qt
from PySide6.QtWidgets import (
    QAbstractItemView,
    QCheckBox,
    QComboBox,
    QHBoxLayout,
    QHeaderView,
    QLabel,
    QPushButton,
    QSizePolicy,
    QTableWidget,
    QTableWidgetItem,
    QVBoxLayout,
)

from aamcore.errors import AamError
from aamcore.project.store import (
    load_evaluation,
    load_mapping,
    load_model,
    load_pairs,
    mapping_inputs,
    save_evaluation,
)
from aamcore.steps.mappings import evaluate_mappings, pair_data, train
from curator_gui.model.readiness import train_blocker
from curator_gui.steps.base import StepWidget, reset_job
from curator_gui.widgets.needs import NeedsLabel
from curator_gui.widgets.tools import MUTED, TITLE, Background, JobBar, panel

METHODS = ("theobald", "ridge", "sparse", "gp")
METHOD_HELP = {
    "theobald": "Theobald et al. 2007: the source's deviation carried into the target model (no pairs needed)",
    "ridge": "L2-regularised least squares (Eq. 2-3)",
    "sparse": "L1-regularised least squares (Eq. 5), the paper's best",
    "gp": "multi-output Gaussian process (convolution covariance) for shape; texture by sparse",
    "mean": "the trivial predictor: always the training mean",
}
TRAIN_HELP = "Fit the chosen methods on the accepted pairs, then their leave-one-out errors (saved with the mappings)"
# Short titles: a plot is never narrower than its title, and three must fit a 1024-pixel window.
PARTS = (("upper", "W_u  upper face"), ("lower", "W_l  lower face"), ("texture", "W_t  texture"))


def mode_ticks(n: int, max_labels: int = 8) -> list:
    """Axis ticks of a mapping matrix's ``n`` rows or columns: ``[(position, label)]``.

    Each cell ``i`` spans ``[i, i + 1)`` of the plot, so its tick sits at ``i + 0.5`` and
    is labelled with its mode's number, counted from 1 (pyqtgraph's own ticks fell on
    the cells' edges and halves: "0.5, 1, 1.5" under a 2x4 matrix).  Large matrices get
    every 2nd, 5th, 10th ... mode, keeping the first.
    """
    step = next(s for s in (1, 2, 5, 10, 20, 50, 100, 200, 500, 1000, n) if -(-n // s) <= max_labels)
    return [(i + 0.5, str(i + 1)) for i in range(0, n, step)]


def stages(progress, weights):
    """Split one progress bar (0..1000) over consecutive stages of relative ``weights``."""
    total = float(sum(weights))
    starts = np.concatenate([[0.0], np.cumsum(weights)[:-1]]) / total

    def stage(k):
        def cb(done, tot):
            frac = starts[k] + (weights[k] / total) * (done / max(tot, 1))
            progress(int(round(1000 * frac)), 1000)
        return cb

    return stage


class _Plots(pg.GraphicsLayoutWidget):
    """The heat maps, asking for little room (pyqtgraph's default preferred size is large; the
    step's wrapped notes make the scroll area size the step to its preferred height)."""

    def sizeHint(self):
        return QSize(420, 170)


class TrainStep(StepWidget):
    """Train the mappings, compare them, look at their matrices."""

    key = "train"
    title = "Train"
    summary = "Learn the mappings (theobald, ridge, sparse, gp) from the pairs; compare their leave-one-out errors."
    uses_frame_strip = False

    def __init__(self, window, parent=None):
        super().__init__(window, parent)
        self.project = None
        self.bg = Background(self)
        self.mappings: dict = {}  # method -> {"upper": Regressor, ...}
        self.results: dict = {}  # method -> {"shape_rmse", "texture_rmse"}
        lay = QVBoxLayout(self)
        lay.setContentsMargins(12, 10, 12, 10)
        top = QHBoxLayout()
        t = QLabel("Train the mappings")
        t.setStyleSheet("font-size: 18px; font-weight: 600;")
        top.addWidget(t)
        top.addSpacing(8)
        self.checks = {}
        for m in METHODS:
            c = QCheckBox(m)
            # gp fits hyperparameters by optimisation: minutes, not seconds; opt in.
            c.setChecked(m != "gp")
            c.setToolTip(METHOD_HELP[m] + ("  (slow: minutes)" if m == "gp" else ""))
            self.checks[m] = c
            top.addWidget(c)
        self.train_button = QPushButton("Train and evaluate")
        self.train_button.setToolTip(TRAIN_HELP)
        self.train_button.clicked.connect(self.train)
        self.eval_button = QPushButton("Evaluate only")
        self.eval_button.clicked.connect(self.evaluate)
        top.addStretch(1)
        lay.addLayout(top)
        # The buttons beside the pair count, not after the methods: one row of title, four
        # methods and two buttons was 728 px, wider than a maximised 1024 px window leaves.
        row = QHBoxLayout()
        self.info = QLabel()
        self.info.setStyleSheet(MUTED)
        self.info.setWordWrap(True)
        self.info.setSizePolicy(QSizePolicy.Policy.Ignored, QSizePolicy.Policy.Preferred)
        row.addWidget(self.info, 1)
        row.addWidget(self.train_button)
        row.addWidget(self.eval_button)
        lay.addLayout(row)
        self.needs = NeedsLabel()
        lay.addWidget(self.needs)
        self.job = JobBar()
        lay.addWidget(self.job)

        # The table above the maps, not beside them: three heat maps need the full width of a
        # 1024-pixel window, and the table has at most six rows.
        body = QVBoxLayout()
        # -- the table
        left, ll = panel("tablePanel")
        tt = QLabel("Leave-one-out RMSE")
        tt.setStyleSheet(TITLE)
        ll.addWidget(tt)
        self.table_note = QLabel()
        self.table_note.setWordWrap(True)
        self.table_note.setStyleSheet("color: #ff9f0a; font-size: 11px;")
        self.table_note.hide()
        ll.addWidget(self.table_note)
        self.table = QTableWidget(0, 3)
        self.table.setHorizontalHeaderLabels(["method", "shape (px)", "texture (0-255)"])
        self.table.verticalHeader().hide()
        self.table.setEditTriggers(QAbstractItemView.EditTrigger.NoEditTriggers)
        self.table.setSelectionBehavior(QAbstractItemView.SelectionBehavior.SelectRows)
        self.table.setSelectionMode(QAbstractItemView.SelectionMode.SingleSelection)
        hh = self.table.horizontalHeader()
        hh.setSectionResizeMode(0, QHeaderView.ResizeMode.Stretch)
        hh.setSectionResizeMode(1, QHeaderView.ResizeMode.ResizeToContents)
        hh.setSectionResizeMode(2, QHeaderView.ResizeMode.ResizeToContents)
        self.table.itemSelectionChanged.connect(self._row_chosen)
        ll.addWidget(self.table, 1)
        note = QLabel("Held-out pairs take with them every pair sharing their target frame or with a source "
                      "frame within 2 frames. Lower is better; a method is only useful where it beats mean.")
        note.setWordWrap(True)
        note.setStyleSheet(MUTED + "font-size: 11px;")
        ll.addWidget(note)
        self.table.verticalHeader().setDefaultSectionSize(22)  # five rows without a scroll bar
        self.table.setMinimumHeight(90)
        left.setMaximumHeight(200)
        body.addWidget(left, 0)

        # -- the heatmaps
        right, rl = panel("mapPanel")
        hrow = QHBoxLayout()
        ht = QLabel("Mapping matrices")
        ht.setStyleSheet(TITLE)
        hrow.addWidget(ht)
        hrow.addStretch(1)
        hrow.addWidget(QLabel("Method"))
        self.method_box = QComboBox()
        self.method_box.setMinimumWidth(90)
        self.method_box.currentTextChanged.connect(self.show_matrices)
        hrow.addWidget(self.method_box)
        rl.addLayout(hrow)
        self.plots = _Plots()
        self.plots.setBackground("#1c1c1e")
        self.plot_items = {}
        self.images = {}
        self.bars = {}
        cmap = pg.colormap.get("CET-D1")
        for c, (part, label) in enumerate(PARTS):
            p = self.plots.addPlot(row=0, col=c, title=label)
            p.invertY(True)
            p.setAspectLocked(False)
            p.setLabel("bottom", "source parameter")
            # One "target parameter" label for the row, narrow axes: three maps must fit 1024 pixels.
            if c == 0:
                p.setLabel("left", "target parameter")
            for side in ("bottom", "left"):  # mode numbers: never "(x0.001)"
                p.getAxis(side).enableAutoSIPrefix(False)
            p.hideButtons()
            img = pg.ImageItem(axisOrder="row-major")
            p.addItem(img)
            bar = pg.ColorBarItem(values=(-1, 1), colorMap=cmap, interactive=False, width=8)
            bar.setImageItem(img, insert_in=p)
            self.plot_items[part], self.images[part], self.bars[part] = p, img, bar
        rl.addWidget(self.plots, 1)
        self.map_note = QLabel()
        self.map_note.setStyleSheet(MUTED + "font-size: 11px;")
        self.map_note.setWordWrap(True)
        rl.addWidget(self.map_note)
        body.addWidget(right, 1)
        lay.addLayout(body, 1)
        self._loaded = False
        self._fill_table()

    # ---------------------------------------------------------------- hooks
    def project_changed(self, project, session) -> None:
        self.bg.forget()
        reset_job(self.job)
        self.project = project
        self.info.clear()
        self.mappings, self.results = {}, {}
        self._stale = False
        self._loaded = False
        self.method_box.clear()
        self._fill_table()
        self.show_matrices("")
        if project is not None and self.window.current_step() is self:
            self.activated()

    def activated(self) -> None:
        if self.project is None:
            return
        self.update_info()
        if not self._loaded:
            self._loaded = True
            self.load_saved()
        else:
            self._check_stale()

    def chosen_methods(self) -> list:
        return [m for m in METHODS if self.checks[m].isChecked()]

    def update_info(self) -> None:
        pr = self.project
        if pr is None:  # closed while a job ran (Ctrl+Q during training): nothing to show
            self.info.clear()
            return
        miss = ""
        n_pairs = None
        lp = load_pairs
        if lp is not None:
            try:
                n_pairs = len(lp(pr))
            except Exception:  # the count is only informative here
                n_pairs = None
        trained = [m for m in METHODS if pr.mapping_path(m).exists()]
        shown = n_pairs if n_pairs is not None else "?"
        text = f"{shown} accepted pairs  ·  trained: {', '.join(trained) or 'none yet'}"
        if miss:
            text += "  ·  " + miss
        self.info.setText(text)
        busy = self.job.busy
        status = self.window.status
        why = train_blocker(status) if status is not None else None
        self.needs.show_needs(why)
        self.train_button.setEnabled(not busy and why is None)
        self.train_button.setToolTip(f"Not yet: {why}" if why else TRAIN_HELP)
        self.eval_button.setEnabled(not busy and why is None)
        self.eval_button.setToolTip(f"Not yet: {why}" if why else "Leave-one-out errors of the chosen methods")

    def status_changed(self, status) -> None:
        if self.project is not None:
            self.update_info()
            if self.window.current_step() is self:
                self._check_stale()

    def _check_stale(self) -> None:
        """Mark the table as out of date once the pairs or a model changed (an undo in this step
        took 100 pairs away and the table went on showing their results as current)."""
        if not self.results or self.job.busy:
            return
        try:
            saved = load_evaluation(self.project)
        except AamError:
            return  # load_saved reports a broken file
        stale = saved is None or bool(saved["stale"])
        if stale != self._stale:
            self._stale = stale
            self._fill_table()

    # ---------------------------------------------------------------- work
    _stale = False

    def load_saved(self) -> None:
        """Matrices of the methods trained earlier and their saved leave-one-out results (off the UI thread)."""
        fn = load_mapping
        pr = self.project
        try:
            saved = load_evaluation(pr)
        except AamError as e:
            saved = None
            self.window.show_error(e)
        if saved is not None:
            self.results, self._stale = dict(saved["results"]), saved["stale"]
            self._fill_table()
        methods = [m for m in METHODS if pr.mapping_path(m).exists()]
        if fn is None or not methods:
            return

        def work():
            return {m: fn(pr, m) for m in methods}

        self.bg.call("load", work, on_result=self._mappings_ready, quiet=True)

    def train(self) -> None:
        methods = self.chosen_methods()
        if not methods:
            self.info.setText("Choose at least one method")
            return
        pr = self.project

        def work(progress):
            st = stages(progress, [3, 1, 3])
            # What the mappings are trained on, before reading it: an edit during the job
            # leaves them stale (the model in the loop may rebuild a model meanwhile).
            inputs = mapping_inputs(pr)
            # The pairs' parameters once, for both training and evaluation.
            src, tgt = load_model(pr, pr.source), load_model(pr, pr.target)
            data = pair_data(pr, source_aam=src, target_aam=tgt, progress=st(0))
            regs = train(pr, methods, progress=st(1), data=data, inputs=inputs)
            ev = evaluate_mappings(pr, methods, progress=st(2), data=data)
            return regs, (ev, inputs)

        self._busy(True)
        self.job.run(work, label=f"Training {', '.join(methods)}", on_result=self._trained, percent=True)

    def evaluate(self) -> None:
        pr = self.project
        methods = self.chosen_methods()
        if not methods:
            return
        self._busy(True)

        def work(progress):
            inputs = mapping_inputs(pr)
            return evaluate_mappings(pr, methods, progress=progress), inputs

        self.job.run(work, label="Leave-one-out evaluation", on_result=self._evaluated)

    def _busy(self, on: bool) -> None:
        self.train_button.setEnabled(not on)
        self.eval_button.setEnabled(not on)
        for c in self.checks.values():
            c.setEnabled(not on)
        if on:
            self.job.finished.connect(self._done)

    def _done(self) -> None:
        try:
            self.job.finished.disconnect(self._done)
        except (RuntimeError, TypeError):
            pass
        self._busy(False)
        if self.project is not None:
            # A job cancelled (or failed) while evaluating had saved its mappings already:
            # show them, as the step's line and the files say they are trained.
            saved = {m for m in METHODS if self.project.mapping_path(m).exists()}
            if not saved <= set(self.mappings):
                self.load_saved()
            self.window.refresh_status()  # new mappings: Preview's needs

    def _trained(self, out) -> None:
        regs, evaluated = out
        self._mappings_ready(regs)
        if evaluated[0] is not None:
            self._evaluated(evaluated)
        self.window.statusBar().showMessage(f"Trained {', '.join(regs)} (saved in mappings/)", 5000)

    def _evaluated(self, out) -> None:
        """``(results, inputs)``: the leave-one-out results and what they were computed on."""
        ev, inputs = out
        self.results.update(ev)
        self._stale = False
        try:
            # Kept with the mappings: the table is there again when the project is reopened.
            self.results = dict(save_evaluation(self.project, ev, inputs=inputs))
        except AamError as e:
            self.window.show_error(e)
        self._fill_table()

    def _mappings_ready(self, regs) -> None:
        self.mappings.update(regs)
        current = self.method_box.currentText()
        self.method_box.blockSignals(True)
        self.method_box.clear()
        names = [m for m in METHODS if m in self.mappings]
        self.method_box.addItems(names)
        self.method_box.blockSignals(False)
        pick = current if current in names else ("sparse" if "sparse" in names else (names[0] if names else ""))
        self.method_box.setCurrentText(pick)
        self.show_matrices(pick)
        self._fill_table()

    # ---------------------------------------------------------------- display
    def _fill_table(self) -> None:
        rows = [m for m in METHODS if m in self.results or m in self.mappings]
        unmeasured = [m for m in rows if m not in self.results]
        if self._stale and self.results:
            note = "Saved results from before the pairs or a model changed: Evaluate only to measure again."
        elif unmeasured:  # trained elsewhere (aamcore train) or before an evaluation was kept
            note = f"Not evaluated yet: {', '.join(unmeasured)} (\u201c-\u201d). Evaluate only measures them."
        else:
            note = ""
        self.table_note.setText(note)
        self.table_note.setVisible(bool(note))
        rows += ["mean"] if "mean" in self.results else []
        self.table.blockSignals(True)
        self.table.setRowCount(len(rows))
        best = {}
        for key in ("shape_rmse", "texture_rmse"):
            vals = [(self.results[m][key], m) for m in rows if m in self.results and m != "mean"]
            if vals:
                best[key] = min(vals)[1]
        for r, m in enumerate(rows):
            res = self.results.get(m)
            name = QTableWidgetItem(m + ("  (baseline)" if m == "mean" else ""))
            name.setToolTip(METHOD_HELP.get(m, ""))
            self.table.setItem(r, 0, name)
            for c, key in ((1, "shape_rmse"), (2, "texture_rmse")):
                txt = f"{res[key]:.2f}" if res is not None and res.get(key) is not None else "-"
                it = QTableWidgetItem(txt)
                it.setTextAlignment(Qt.AlignmentFlag.AlignRight | Qt.AlignmentFlag.AlignVCenter)
                if best.get(key) == m:
                    f = it.font()
                    f.setBold(True)
                    it.setFont(f)
                    it.setForeground(pg.mkColor("#34c759"))
                if m == "mean":
                    it.setForeground(pg.mkColor("#8e8e93"))
                elif self._worse_than_mean(m, key):
                    # Said, not only implied by the note below: such a map predicts worse than
                    # no map at all (wild pairs' theobald: 3.83 px against mean's 0.67).
                    it.setForeground(pg.mkColor("#ff9f0a"))
                    it.setToolTip(f"worse than mean ({self.results['mean'][key]:.2f}): this method "
                                  "predicts worse than the target's mean face")
                self.table.setItem(r, c, it)
        self.table.blockSignals(False)

    def _worse_than_mean(self, method: str, key: str) -> bool:
        mine, base = self.results.get(method, {}).get(key), self.results.get("mean", {}).get(key)
        return mine is not None and base is not None and mine > base

    def _row_chosen(self) -> None:
        rows = self.table.selectionModel().selectedRows()
        if rows:
            m = self.table.item(rows[0].row(), 0).text().split()[0]
            if m in self.mappings:
                self.method_box.setCurrentText(m)

    def _blank(self, part: str) -> None:
        """No matrix for ``part``: no image, no numbers on the axes (pyqtgraph's defaults
        read -400..400) and no colour bar (its -1..1 belonged to no matrix)."""
        self.images[part].clear()
        self.bars[part].hide()
        for side in ("bottom", "left"):
            self.plot_items[part].getAxis(side).setTicks([[]])

    def show_matrices(self, method: str) -> None:
        regs = self.mappings.get(method)
        if not regs:
            for part, _ in PARTS:
                self._blank(part)
            self.map_note.setText("Train a method to see its matrices." if self.project is not None else "")
            return
        notes = []
        for part, _ in PARTS:
            reg = regs.get(part)
            W = None
            if reg is not None:
                try:
                    W = np.asarray(reg.matrices().get("W"), dtype=float)
                except Exception:  # e.g. the mean predictor has no matrix
                    W = None
            img, bar, p = self.images[part], self.bars[part], self.plot_items[part]
            if W is None or W.ndim != 2 or W.size == 0:
                self._blank(part)
                notes.append(f"{part}: no matrix")
                continue
            m = float(np.nanmax(np.abs(W))) or 1.0
            img.setImage(W, autoLevels=False)
            bar.setLevels((-m, m))
            bar.show()
            p.setRange(xRange=(0, W.shape[1]), yRange=(0, W.shape[0]), padding=0)
            p.getAxis("bottom").setTicks([mode_ticks(W.shape[1])])
            p.getAxis("left").setTicks([mode_ticks(W.shape[0])])
            sub = getattr(reg, "method", "") or method
            notes.append(f"{part}: {W.shape[0]}×{W.shape[1]}" + (f" ({sub})" if sub != method else ""))
        self.map_note.setText(f"{method}:  " + "  ·  ".join(notes)
                              + "  ·  rows: target parameters, columns: source parameters; colour: weight")
