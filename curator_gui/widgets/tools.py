"""Shared widgets of the steps after landmarking (Reference, Correspondences, Train, Preview) and the export dialog.

- :class:`JobBar`: a progress bar with a Cancel button that runs one
  :class:`curator_gui.workers.Worker` at a time (errors in a dialog, cancel silent);
- :func:`to_qimage` / :class:`ImageView`: numpy images on screen, scaled to fit;
- :func:`frame_id_text`: ``clip:index`` as the CLI writes it.

Nothing here computes anything about faces: the steps hold no algorithm.
"""

from __future__ import annotations

import numpy as np
from PySide6.QtCore import QObject, QPointF, QRectF, QSize, Qt, Signal
from PySide6.QtGui import QColor, QImage, QPainter, QPen, QPixmap
from PySide6.QtWidgets import (
    QFrame,
    QHBoxLayout,
    QLabel,
    QProgressBar,
    QPushButton,
    QSizePolicy,
    QSlider,
    QStyle,
    QStyleOptionSlider,
    QVBoxLayout,
    QWidget,
)

from aamcore.errors import Cancelled
from aamcore.markup import IBUG68
from curator_gui.errors import show_error
from curator_gui.widgets.elided_label import ElidedLabel
from curator_gui.workers import Worker, start

MUTED = "color: #8e8e93;"

#: Workers still running, kept alive here (not by the widget that started them): a widget
#: closed mid-job must not take the worker's signals with it while the pool thread runs.
_RUNNING: set = set()


def _guard(fn):
    """A slot that does nothing once its widget is gone (a window closed while a job ran)."""
    def slot(*args):
        try:
            fn(*args)
        except RuntimeError as e:
            if "already deleted" not in str(e) and "has been deleted" not in str(e):
                raise
    return slot


def _keep_until_finished(w: Worker) -> None:
    _RUNNING.add(w)
    w.signals.finished.connect(lambda w=w: _RUNNING.discard(w))
TITLE = "font-size: 15px; font-weight: 600;"


def frame_id_text(fid) -> str:
    """``(clip, index)`` -> ``clip:index`` (0-based, as the CLI)."""
    if fid is None:
        return "-"
    return f"{fid[0]}:{int(fid[1])}"


# ------------------------------------------------------------------ images
def to_qimage(img) -> QImage:
    """(H, W, 3) uint8 RGB, or (H, W) grey (uint8, or float in [0, 1]; NaN black), as an owned QImage."""
    a = np.asarray(img)
    if a.ndim == 2:
        if a.dtype != np.uint8:
            a = np.clip(np.nan_to_num(a.astype(np.float64), nan=0.0) * 255.0 + 0.5, 0, 255).astype(np.uint8)
        a = np.ascontiguousarray(a)
        h, w = a.shape
        return QImage(a.data, w, h, w, QImage.Format.Format_Grayscale8).copy()
    a = np.ascontiguousarray(a[..., :3], dtype=np.uint8)
    h, w = a.shape[:2]
    return QImage(a.data, w, h, 3 * w, QImage.Format.Format_RGB888).copy()


def display_copy(img, points, max_side: int):
    """``(QImage, points)`` of an RGB frame shrunk to at most ``max_side`` pixels on its long
    side (smooth; never enlarged), its landmarks scaled with it (safe on a worker thread)."""
    q = to_qimage(img)
    pts = np.asarray(points, dtype=np.float64)
    side = max(q.width(), q.height())
    if side <= max_side:
        return q, pts
    small = q.scaled(max(1, round(q.width() * max_side / side)), max(1, round(q.height() * max_side / side)),
                     Qt.AspectRatioMode.IgnoreAspectRatio, Qt.TransformationMode.SmoothTransformation)
    f = np.array([small.width() / q.width(), small.height() / q.height()])
    return small, (pts + 0.5) * f - 0.5


def thumbnail(img, width: int) -> QImage:
    """A smooth thumbnail ``width`` pixels wide (safe on a worker thread: QImage, not QPixmap)."""
    q = img if isinstance(img, QImage) else to_qimage(img)
    return q.scaledToWidth(int(width), Qt.TransformationMode.SmoothTransformation)


def face_crop(img, points, size: int, margin: float = 0.3, draw: bool = False) -> QImage:
    """A square ``size`` x ``size`` crop of ``img`` around the landmarks (display only).

    The box is the points' bounding square grown by ``margin`` on each side, so
    faces of different frames and subjects show at the same scale, as in the
    paper's Fig. 3; without finite points the whole frame is scaled instead.
    ``draw``: the landmarks and their contours drawn on the crop at its own scale
    (on a whole HD frame scaled into a panel they were dots under a pixel).
    """
    q = img if isinstance(img, QImage) else to_qimage(img)
    pts = None if points is None else np.asarray(points, dtype=float)
    if pts is None or pts.ndim != 2 or not np.isfinite(pts).all():
        return q.scaled(size, size, Qt.AspectRatioMode.KeepAspectRatio, Qt.TransformationMode.SmoothTransformation)
    (x0, y0), (x1, y1) = pts.min(0), pts.max(0)
    side = max(x1 - x0, y1 - y0) * (1 + 2 * margin)
    cx, cy = (x0 + x1) / 2, (y0 + y1) / 2 - 0.05 * side  # a little forehead: the brows matter
    from PySide6.QtCore import QRect

    r = QRect(int(round(cx - side / 2)), int(round(cy - side / 2)), int(round(side)), int(round(side)))
    out = QImage(r.width(), r.height(), QImage.Format.Format_RGB888)
    out.fill(QColor(20, 20, 22))
    p = QPainter(out)
    p.drawImage(0, 0, q, r.x(), r.y(), r.width(), r.height())
    p.end()
    out = out.scaled(size, size, Qt.AspectRatioMode.KeepAspectRatio, Qt.TransformationMode.SmoothTransformation)
    if draw:
        f = out.width() / max(r.width(), 1)
        out = _contours(out, (pts - [r.x(), r.y()] + 0.5) * f - 0.5)
    return out


def _contours(img: QImage, pts: np.ndarray) -> QImage:
    """``img`` with the iBUG contours between the 68 points, and the points (:func:`with_points`)."""
    out = img.convertToFormat(QImage.Format.Format_RGB888)
    p = QPainter(out)
    p.setRenderHint(QPainter.RenderHint.Antialiasing)
    line = QColor(52, 199, 89, 170)
    p.setPen(QPen(line, 1.2))
    for i, j in IBUG68.lines:
        p.drawLine(QPointF(*pts[i]), QPointF(*pts[j]))
    p.end()
    return with_points(out, pts, radius=max(1.6, out.width() / 180))


def side_by_side(a: QImage, b: QImage, gap: int = 4) -> QImage:
    """Two images next to each other on a dark ground (the accepted-pair thumbnails)."""
    h = max(a.height(), b.height())
    out = QImage(a.width() + gap + b.width(), h, QImage.Format.Format_RGB888)
    out.fill(QColor(20, 20, 22))
    p = QPainter(out)
    p.drawImage(0, (h - a.height()) // 2, a)
    p.drawImage(a.width() + gap, (h - b.height()) // 2, b)
    p.end()
    return out


def with_points(img: QImage, points, colour=None, radius: float = 1.6) -> QImage:
    """A copy of ``img`` with landmark dots drawn on it (display only); green by default."""
    colour = QColor(52, 199, 89) if colour is None else colour
    out = img.convertToFormat(QImage.Format.Format_RGB888)
    if points is None:
        return out
    pts = np.asarray(points, dtype=float)
    if pts.ndim != 2 or not np.isfinite(pts).all():
        return out
    p = QPainter(out)
    p.setRenderHint(QPainter.RenderHint.Antialiasing)
    p.setPen(QPen(colour, 0.8))
    p.setBrush(colour)
    for x, y in pts:
        p.drawEllipse(QRectF(x - radius, y - radius, 2 * radius, 2 * radius))
    p.end()
    return out


class ImageView(QLabel):
    """Shows one image scaled to fit, aspect kept; a caption when there is none."""

    clicked = Signal()

    def __init__(self, placeholder: str = "", min_size=None, parent=None):
        super().__init__(parent)
        min_size = QSize(160, 120) if min_size is None else min_size
        self._image: QImage | None = None
        self._placeholder = placeholder
        self.setAlignment(Qt.AlignmentFlag.AlignCenter)
        self.setMinimumSize(min_size)
        self.setSizePolicy(QSizePolicy.Policy.Expanding, QSizePolicy.Policy.Expanding)
        self.setStyleSheet("background: #141416; color: #8e8e93; border-radius: 4px;")
        self.setText(placeholder)

    def set_image(self, image) -> None:
        """A QImage or numpy image; None shows the placeholder."""
        if image is None:
            self._image = None
            self.setPixmap(QPixmap())
            self.setText(self._placeholder)
            return
        self._image = image if isinstance(image, QImage) else to_qimage(image)
        self._rescale()

    def set_placeholder(self, text: str) -> None:
        self._placeholder = text
        if self._image is None:
            self.setText(text)

    def image(self):
        return self._image

    def _rescale(self) -> None:
        if self._image is None:
            return
        pm = QPixmap.fromImage(self._image).scaled(
            self.size(), Qt.AspectRatioMode.KeepAspectRatio, Qt.TransformationMode.SmoothTransformation
        )
        self.setPixmap(pm)

    def resizeEvent(self, event) -> None:
        super().resizeEvent(event)
        self._rescale()

    def mousePressEvent(self, event) -> None:
        self.clicked.emit()
        super().mousePressEvent(event)

    def sizeHint(self) -> QSize:
        return self.minimumSize()


def ei_view(size: int = 96) -> ImageView:
    """A fixed-size view for an Expression Image (nearest-neighbour would be blocky; smooth reads better)."""
    v = ImageView("EI", QSize(size, size))
    v.setFixedSize(size, size)
    return v


# ------------------------------------------------------------------ jobs
class FrameSlider(QSlider):
    """A horizontal slider that jumps to where its groove is clicked (a plain QSlider steps
    by a page, 10 frames, towards the click: a GUI review clicked frame 40 and got 10)."""

    def __init__(self, parent=None):
        super().__init__(Qt.Orientation.Horizontal, parent)

    def mousePressEvent(self, event) -> None:
        if event.button() == Qt.MouseButton.LeftButton:
            opt = QStyleOptionSlider()
            self.initStyleOption(opt)
            handle = self.style().subControlRect(QStyle.ComplexControl.CC_Slider, opt,
                                                 QStyle.SubControl.SC_SliderHandle, self)
            if not handle.contains(event.position().toPoint()):
                groove = self.style().subControlRect(QStyle.ComplexControl.CC_Slider, opt,
                                                     QStyle.SubControl.SC_SliderGroove, self)
                x = int(event.position().x()) - groove.x() - handle.width() // 2
                span = max(groove.width() - handle.width(), 1)
                self.setValue(QStyle.sliderValueFromPosition(self.minimum(), self.maximum(), x, span))
                self.sliderMoved.emit(self.value())
        super().mousePressEvent(event)


class JobBar(QWidget):
    """Progress bar, label and Cancel button for one off-thread job at a time.

    ``run(fn, *args, label=..., on_result=..., progress=True, **kwargs)`` starts
    ``fn`` on the pool; while it runs the bar shows ``done / total`` and Cancel
    makes the next progress call raise :class:`aamcore.errors.Cancelled`.
    Errors appear as a dialog with the library's message (a cancel only says
    "Cancelled" here).  ``busy`` tells whether a job runs; ``finished`` fires after
    ``on_result`` / the error.
    """

    finished = Signal()

    def __init__(self, parent=None):
        super().__init__(parent)
        row = QHBoxLayout(self)
        row.setContentsMargins(0, 0, 0, 0)
        # One line that gives way, ending in "…" (the whole text in its tooltip): on one line
        # "Computing the SSIM matrix" beside the bar made the Correspondences step scroll
        # sideways at 1024 px, and wrapped to two lines it was cut in half by the Preview's
        # bar of fixed height ("Transferring d0 (sparse)").
        self.label = ElidedLabel()
        self.label.setStyleSheet(MUTED)
        self.bar = QProgressBar()
        self.bar.setMinimumWidth(160)
        self.bar.setMaximumHeight(16)
        self.bar.setTextVisible(True)
        self.cancel_button = QPushButton("Cancel")
        self.cancel_button.clicked.connect(self.cancel)
        row.addWidget(self.label, 1)
        row.addWidget(self.bar, 2)
        row.addWidget(self.cancel_button)
        self.worker: Worker | None = None
        self.last_error: BaseException | None = None
        self._idle("")

    @property
    def busy(self) -> bool:
        return self.worker is not None

    def _idle(self, text: str) -> None:
        self.bar.hide()
        self.cancel_button.hide()
        self.label.setText(text)
        self.label.setVisible(bool(text))

    def run(self, fn, *args, label: str = "Working", on_result=None, progress: bool = True,
            cancellable: bool = True, percent: bool = False, **kwargs) -> Worker:
        """Run ``fn`` on a worker thread, showing its progress (counts, or a percentage with
        ``percent`` when its total is a scale of stages, not things a user could count)."""
        if self.worker is not None:
            self.worker.cancel()
        w = Worker(fn, *args, with_progress=progress, **kwargs)
        self.worker = w
        _keep_until_finished(w)
        self.last_error = None
        self.label.setText(label)
        self.label.show()
        self.bar.setRange(0, 0)  # busy until the first progress call
        self.bar.show()
        self.cancel_button.setVisible(cancellable and progress)
        self.cancel_button.setEnabled(True)

        def on_progress(d, t, w=w):
            if self.worker is w:
                self.bar.setRange(0, max(int(t), 1))
                self.bar.setValue(int(d))
                self.bar.setFormat(f"{round(100 * d / max(t, 1))} %" if percent else f"{d} / {t}")

        sent = []  # whether ``finished`` went out for this worker

        def finish():
            # Once per worker, and right after its result or error: ``busy`` turns
            # False in the same slot, so no one sees an idle bar whose ``finished``
            # is still queued behind the worker thread's own signal.
            if not sent:
                sent.append(True)
                self.finished.emit()

        def on_res(out, w=w):
            if self.worker is w:
                self.worker = None
                self._idle("")
                if on_result is not None:
                    on_result(out)
                finish()

        def on_err(e, w=w):
            if self.worker is w:
                self.worker = None
                self.last_error = e
                if isinstance(e, Cancelled):
                    self._idle("Cancelled")
                else:
                    self._idle("Failed: " + str(e).splitlines()[0][:120] if str(e) else "Failed")
                    show_error(self.window(), e)
                finish()

        def on_fin(w=w):
            finish()  # a superseded worker (its result was dropped) ends here

        w.signals.progress.connect(_guard(on_progress))
        w.signals.result.connect(_guard(on_res))
        w.signals.error.connect(_guard(on_err))
        w.signals.finished.connect(_guard(on_fin))
        start(w)
        return w

    def cancel(self) -> None:
        if self.worker is not None:
            self.worker.cancel()
            self.cancel_button.setEnabled(False)
            self.label.setText("Cancelling...")


class Background(QObject):
    """Fire-and-forget off-thread calls whose results only matter if still wanted.

    ``call(key, fn, *args, on_result=...)``: a newer call with the same key makes
    older results be dropped (the latest slider position wins).  Errors go to a
    dialog unless ``quiet``.
    """

    def __init__(self, parent=None):
        super().__init__(parent)
        self._latest: dict = {}

    def call(self, key, fn, *args, on_result=None, quiet: bool = False, on_error=None, **kwargs) -> Worker:
        w = Worker(fn, *args, **kwargs)
        self._latest[key] = w
        _keep_until_finished(w)

        def res(out, w=w):
            if self._latest.get(key) is w and on_result is not None:
                on_result(out)

        def err(e, w=w):
            if self._latest.get(key) is not w:
                return
            if on_error is not None:
                on_error(e)
            elif not quiet and not isinstance(e, Cancelled):
                show_error(self.parent() if isinstance(self.parent(), QWidget) else None, e)

        def fin(w=w):
            if self._latest.get(key) is w:
                del self._latest[key]

        w.signals.result.connect(_guard(res))
        w.signals.error.connect(_guard(err))
        w.signals.finished.connect(_guard(fin))
        start(w)
        return w

    def pending(self, key=None) -> bool:
        return bool(self._latest) if key is None else key in self._latest

    def forget(self) -> None:
        """Drop every pending result (a project was closed)."""
        for w in self._latest.values():
            w.cancel()
        self._latest.clear()


def panel(name: str, margins: int = 8):
    """A bordered panel of a step (``QFrame`` named ``name``) and its vertical layout."""
    frame = QFrame()
    frame.setObjectName(name)
    # Scoped to the name: a plain "QFrame { ... }" would also frame every child QFrame.
    frame.setStyleSheet(f"#{name} {{ border: 1px solid #3a3a3e; border-radius: 6px; }}")
    lay = QVBoxLayout(frame)
    lay.setContentsMargins(margins, margins, margins, margins)
    return frame, lay
