"""Browsing a project: the subject / clip tree and the frame strip with thumbnails.

Thumbnails are decoded off the UI thread by :class:`ThumbnailWorker`, which
decodes the whole clip sequentially (far cheaper than seeking) and also puts
every full frame into the shared :class:`~curator_gui.model.frames.FrameCache`,
so that stepping through the clip afterwards never waits for the decoder.
"""

from __future__ import annotations

import time

from PySide6.QtCore import QAbstractListModel, QObject, QRect, QRunnable, QSize, Qt, Signal
from PySide6.QtGui import QBrush, QColor, QFont, QPainter, QPen, QPixmap
from PySide6.QtWidgets import (
    QAbstractItemView,
    QHeaderView,
    QListView,
    QStyle,
    QStyledItemDelegate,
    QTreeWidget,
    QTreeWidgetItem,
)

from aamcore.errors import Cancelled
from curator_gui.model.store import ANNOTATED, LOST, NONE, TRACKED
from curator_gui.widgets.editor_view import qimage_from_rgb

THUMB_W, THUMB_H = 96, 77  # 360x288 scaled by 0.27: the demo clips' aspect
STATE_COLOURS = {
    # Purple: off the green-yellow-red scale of fit quality (a green "annotated" bar looked
    # the same as a well-tracked frame's) and apart from the tracked blue.
    ANNOTATED: QColor(191, 90, 242),
    TRACKED: QColor(10, 132, 255),
    NONE: QColor(120, 120, 128),
    LOST: QColor(255, 69, 58),
}
STATE_LABELS = {ANNOTATED: "annotated", TRACKED: "tracked", NONE: "no landmarks",
                LOST: "lost by the tracker: annotate it (or a neighbour), then build and track again"}
LOST_COLOUR = QColor(255, 159, 10)  # the clip tree's lost counts: a warning, not an error
#: Fit-quality colours of tracked frames (issue 16): trusted fits by score, lost frames red.
QUALITY_GOOD, QUALITY_FAIR, QUALITY_LOST = QColor(48, 209, 88), QColor(255, 204, 0), QColor(255, 59, 48)


def quality_colour(score: float, lost: bool) -> QColor:
    """Green for a fit score up to 0.5, through yellow at 1 (the tracker's limit), red when lost."""
    if lost or not score == score:  # NaN: no fit
        return QUALITY_LOST
    t = min(max((float(score) - 0.5) / 0.5, 0.0), 1.0)
    a, b = (QUALITY_GOOD, QUALITY_FAIR) if t < 1.0 else (QUALITY_FAIR, QUALITY_LOST)
    return QColor(int(a.red() + (b.red() - a.red()) * t), int(a.green() + (b.green() - a.green()) * t),
                  int(a.blue() + (b.blue() - a.blue()) * t))


# ---------------------------------------------------------------------- thumbnails off-thread
class _ThumbSignals(QObject):
    thumbnails = Signal(str, str, object)  # subject, clip, [(index, QImage), ...]
    progress = Signal(int, int)
    finished = Signal(str, str)
    error = Signal(object)


class ThumbnailWorker(QRunnable):
    """Decode every frame of a clip: thumbnails for the strip, full frames for the cache.

    Uses its own ``VideoReader`` so the UI thread's reader is never blocked.  Thumbnails
    go out in batches, at most every :data:`BATCH_S`: one signal a frame made the UI
    thread take a fast decode's 75 thumbnails (and as many progress updates) in one go,
    a 100 ms stall of the editor after going back to a clip.
    """

    #: Seconds between two batches of thumbnails.
    BATCH_S = 0.05

    def __init__(self, project, cache, subject: str, clip: str):
        super().__init__()
        self.project, self.cache, self.subject, self.clip = project, cache, subject, clip
        self.signals = _ThumbSignals()
        self.cancelled = False

    def cancel(self) -> None:
        self.cancelled = True

    def run(self) -> None:
        from aamcore.io.video.reader import VideoReader

        try:
            with VideoReader(self.project.clip_path(self.subject, self.clip), cache_size=0) as r:
                n = len(r)
                batch, sent = [], time.perf_counter()
                for i, frame in enumerate(r.iter_frames()):
                    if self.cancelled:
                        raise Cancelled()
                    self.cache.put((self.subject, self.clip, i), frame)
                    img = qimage_from_rgb(frame).scaled(
                        THUMB_W, THUMB_H, Qt.AspectRatioMode.KeepAspectRatio, Qt.TransformationMode.SmoothTransformation
                    )
                    batch.append((i, img))
                    if time.perf_counter() - sent >= self.BATCH_S or i + 1 == n:
                        self.signals.thumbnails.emit(self.subject, self.clip, batch)
                        self.signals.progress.emit(i + 1, n)
                        batch, sent = [], time.perf_counter()
                if batch:  # fewer frames than the header said
                    self.signals.thumbnails.emit(self.subject, self.clip, batch)
        except Cancelled:
            pass
        except Exception as e:  # reported in a dialog by the window
            self.signals.error.emit(e)
        finally:
            self.signals.finished.emit(self.subject, self.clip)


# ---------------------------------------------------------------------- frame strip
class FrameStripModel(QAbstractListModel):
    """The frames of one clip: index, thumbnail and annotation state."""

    StateRole = Qt.ItemDataRole.UserRole + 1
    #: ``(score, lost)`` of a tracked frame's fit, or None.
    QualityRole = Qt.ItemDataRole.UserRole + 2

    def __init__(self, parent=None):
        super().__init__(parent)
        self.subject = self.clip = None
        self.states: list = []
        self.thumbs: dict = {}  # (subject, clip) -> {index: QPixmap}
        self.quality: dict = {}  # (subject, clip) -> (score (N,), lost (N,)) of its track

    def set_quality(self, subject: str, clip: str, score, lost) -> None:
        """Fit quality of a clip's track (``Track.score``, ``Track.lost``); None: forget it."""
        if score is None:
            self.quality.pop((subject, clip), None)
        else:
            self.quality[(subject, clip)] = ([float(v) for v in score], [bool(v) for v in lost])
        if (subject, clip) == (self.subject, self.clip) and self.states:
            self.dataChanged.emit(self.index(0), self.index(len(self.states) - 1), [self.QualityRole])

    def frame_quality(self, index: int):
        q = self.quality.get((self.subject, self.clip))
        if q is None or not 0 <= index < len(q[0]):
            return None
        return q[0][index], q[1][index]

    def set_clip(self, subject: str, clip: str, states: list) -> None:
        self.beginResetModel()
        self.subject, self.clip, self.states = subject, clip, list(states)
        self.endResetModel()

    def has_thumbnails(self, subject: str, clip: str) -> bool:
        t = self.thumbs.get((subject, clip), {})
        return len(t) > 0

    def set_thumbnails(self, subject: str, clip: str, items) -> None:
        """Thumbnails ``[(index, QImage), ...]`` of a clip; one redraw for the batch."""
        thumbs = self.thumbs.setdefault((subject, clip), {})
        for index, image in items:
            thumbs[index] = QPixmap.fromImage(image)
        rows = [i for i, _ in items if 0 <= i < len(self.states)]
        if (subject, clip) == (self.subject, self.clip) and rows:
            self.dataChanged.emit(self.index(min(rows)), self.index(max(rows)), [Qt.ItemDataRole.DecorationRole])

    def set_state(self, index: int, state: str) -> None:
        if 0 <= index < len(self.states) and self.states[index] != state:
            self.states[index] = state
            mi = self.index(index)
            self.dataChanged.emit(mi, mi, [self.StateRole])

    def rowCount(self, parent=None) -> int:
        # A flat list: only the invisible root (no parent) has rows.
        return 0 if parent is not None and parent.isValid() else len(self.states)

    def data(self, index, role=Qt.ItemDataRole.DisplayRole):
        if not index.isValid():
            return None
        i = index.row()
        if role == Qt.ItemDataRole.DisplayRole:
            return str(i)
        if role == Qt.ItemDataRole.DecorationRole:
            return self.thumbs.get((self.subject, self.clip), {}).get(i)
        if role == self.StateRole:
            return self.states[i]
        if role == self.QualityRole:
            return self.frame_quality(i) if self.states[i] != ANNOTATED else None
        if role == Qt.ItemDataRole.ToolTipRole:
            q = self.frame_quality(i) if self.states[i] != ANNOTATED else None
            extra = "" if q is None else (" - lost (no trusted fit)" if q[1] else f" - fit score {q[0]:.2f}")
            return f"{self.clip}:{i} - {STATE_LABELS[self.states[i]]}{extra}"
        return None


class FrameDelegate(QStyledItemDelegate):
    """Draws a frame: thumbnail, index, and a bar in the state's colour (hollow when tracked).

    Fonts and pens are made once: the strip repaints on every frame switch.
    """

    def __init__(self, parent=None):
        super().__init__(parent)
        self._font = QFont()
        self._font.setPointSizeF(8.5)
        self._bold = QFont(self._font)
        self._bold.setBold(True)
        self._tracked_pen = QPen(STATE_COLOURS[TRACKED], 1.5, Qt.PenStyle.DashLine)
        self._current_pen = QPen(QColor(255, 214, 10), 2)

    def sizeHint(self, option, index) -> QSize:
        return QSize(THUMB_W + 8, THUMB_H + 24)

    def paint(self, painter: QPainter, option, index) -> None:
        painter.save()
        r = option.rect
        current = bool(option.state & QStyle.StateFlag.State_Selected)
        painter.fillRect(r, QColor(60, 60, 66) if current else QColor(42, 42, 46))
        thumb = index.data(Qt.ItemDataRole.DecorationRole)
        img_rect = QRect(r.x() + 4, r.y() + 4, THUMB_W, THUMB_H)
        if isinstance(thumb, QPixmap) and not thumb.isNull():
            painter.drawPixmap(img_rect, thumb)
        else:
            painter.fillRect(img_rect, QColor(28, 28, 30))
        state = index.data(FrameStripModel.StateRole)
        colour = STATE_COLOURS.get(state, STATE_COLOURS[NONE])
        bar = QRect(r.x() + 4, img_rect.bottom() + 3, THUMB_W, 5)
        quality = index.data(FrameStripModel.QualityRole)
        if state == ANNOTATED:
            painter.fillRect(bar, colour)
        elif quality is not None:
            # the clip bar coloured by fit quality: where to look first
            painter.fillRect(bar, quality_colour(*quality))
        elif state == TRACKED:
            painter.setPen(self._tracked_pen)
            painter.drawRect(bar.adjusted(0, 0, -1, -1))
        elif state == LOST:
            # Hatched red: tracked, but the fit failed (no landmarks to show or transfer).
            painter.fillRect(bar, QBrush(colour, Qt.BrushStyle.BDiagPattern))
            painter.setPen(QPen(colour, 1))
            painter.drawRect(bar.adjusted(0, 0, -1, -1))
        painter.setPen(QColor(235, 235, 240) if current else QColor(180, 180, 186))
        painter.setFont(self._bold if current else self._font)
        text_rect = QRect(r.x(), bar.bottom() + 1, r.width(), r.bottom() - bar.bottom())
        painter.drawText(text_rect, Qt.AlignmentFlag.AlignCenter, index.data(Qt.ItemDataRole.DisplayRole))
        if current:
            painter.setPen(self._current_pen)
            painter.drawRect(r.adjusted(1, 1, -1, -1))
        painter.restore()


class FrameStrip(QListView):
    """A horizontal strip of the current clip's frames; a click shows that frame."""

    frameClicked = Signal(int)

    def __init__(self, parent=None):
        super().__init__(parent)
        self.strip_model = FrameStripModel(self)
        self.setModel(self.strip_model)
        self.setItemDelegate(FrameDelegate(self))
        self.setFlow(QListView.Flow.LeftToRight)
        self.setWrapping(False)
        self.setUniformItemSizes(True)
        self.setHorizontalScrollMode(QAbstractItemView.ScrollMode.ScrollPerPixel)
        self.setVerticalScrollBarPolicy(Qt.ScrollBarPolicy.ScrollBarAlwaysOff)
        self.setSelectionMode(QAbstractItemView.SelectionMode.SingleSelection)
        self.setFocusPolicy(Qt.FocusPolicy.NoFocus)  # keys belong to the editor
        self.setFixedHeight(THUMB_H + 24 + self.horizontalScrollBar().sizeHint().height() + 6)
        self.setStyleSheet("QListView { background: #2a2a2e; border: none; }")
        self.clicked.connect(lambda mi: self.frameClicked.emit(mi.row()))

    def show_frame(self, index: int) -> None:
        mi = self.strip_model.index(index)
        if mi.isValid():
            self.setCurrentIndex(mi)
            self.scrollTo(mi, QAbstractItemView.ScrollHint.PositionAtCenter)


# ---------------------------------------------------------------------- subject / clip tree
class SubjectTree(QTreeWidget):
    """Subjects (with their role) and their clips, with annotated-frame counts."""

    clipClicked = Signal(str, str)
    locateRequested = Signal(str, str)  # subject, clip: "Locate file..." (a moved or deleted video)

    def __init__(self, parent=None):
        super().__init__(parent)
        self.setContextMenuPolicy(Qt.ContextMenuPolicy.CustomContextMenu)
        self.customContextMenuRequested.connect(self._menu)
        self.setHeaderLabels(["Subject / clip", "Annotated"])
        self.missing: set = set()  # (subject, clip) whose video file is not found
        self.changed: set = set()  # (subject, clip) whose video file is another than it was added with
        self.setRootIsDecorated(True)
        self.setUniformRowHeights(True)
        self.setFocusPolicy(Qt.FocusPolicy.NoFocus)
        # The counts must stay visible however narrow the dock: the names take the rest.
        self.header().setStretchLastSection(False)
        self.header().setSectionResizeMode(0, QHeaderView.ResizeMode.Stretch)
        self.header().setSectionResizeMode(1, QHeaderView.ResizeMode.ResizeToContents)
        self._items: dict = {}
        self.itemClicked.connect(self._clicked)

    def set_project(self, project, store) -> None:
        self.clear()
        self._items = {}
        if project is None:
            return
        for name, subject in project.subjects.items():
            top = QTreeWidgetItem([f"{name}  ({subject.role})", ""])
            f = top.font(0)
            f.setBold(True)
            top.setFont(0, f)
            top.setData(0, Qt.ItemDataRole.UserRole, (name, None))
            self.addTopLevelItem(top)
            for clip in project.clip_names(name):
                item = QTreeWidgetItem([clip, ""])
                item.setData(0, Qt.ItemDataRole.UserRole, (name, clip))
                item.setTextAlignment(1, Qt.AlignmentFlag.AlignRight | Qt.AlignmentFlag.AlignVCenter)
                top.addChild(item)
                self._items[(name, clip)] = item
            top.setExpanded(True)
        self.refresh_counts(project, store)

    def refresh_counts(self, project, store, subject=None, clip=None) -> None:
        """Redraw the annotated counts (one clip, or all)."""
        keys = [(subject, clip)] if subject is not None else list(self._items)
        for s, c in keys:
            item = self._items.get((s, c))
            if item is None:
                continue
            n = project.clip(s, c).n_frames
            k = len(store.annotated_indices(s, c))
            try:
                lost = store.lost_count(s, c)
            except Exception:  # a broken track file: the editor reports it when the clip is shown
                lost = None
            text = f"{k} / {n}"
            tip = f"{s}/{c}: {k} of {n} frames annotated"
            if lost is not None:
                tip += f", tracked ({lost} frames lost)" if lost else ", tracked"
                if lost:
                    text += f" · {lost} lost"
            colour = STATE_COLOURS[ANNOTATED] if k else STATE_COLOURS[NONE]
            item.setForeground(0, self.palette().text().color())
            if lost:
                colour = LOST_COLOUR
                tip += ": annotate a few of the lost frames (red in the frame strip), then build and track again"
            if (s, c) in self.missing:
                text = "missing"
                item.setForeground(0, STATE_COLOURS[LOST])
                colour = STATE_COLOURS[LOST]
                tip = f"{s}/{c}: the video file is missing: right-click, Locate file..."
            elif (s, c) in self.changed:
                text = "changed"
                item.setForeground(0, STATE_COLOURS[LOST])
                colour = STATE_COLOURS[LOST]
                tip = (f"{s}/{c}: the video file changed since the clip was added: right-click, Locate file... "
                       "(the original brings its tracks back; the new one is accepted, its old tracks removed)")
            item.setText(1, text)
            item.setToolTip(0, tip)
            item.setToolTip(1, tip)
            item.setForeground(1, colour)

    def show_clip(self, subject: str, clip: str) -> None:
        item = self._items.get((subject, clip))
        if item is not None and self.currentItem() is not item:
            self.setCurrentItem(item)

    def locate_menu(self, subject: str, clip: str):
        """The clip's context menu (a QMenu with "Locate file...")."""
        from PySide6.QtWidgets import QMenu

        menu = QMenu(self)
        act = menu.addAction("Locate file...")
        act.setToolTip("Point this clip at its video file again (moved or deleted)")
        act.triggered.connect(lambda: self.locateRequested.emit(subject, clip))
        return menu

    def _menu(self, pos) -> None:
        item = self.itemAt(pos)
        if item is None:
            return
        subject, clip = item.data(0, Qt.ItemDataRole.UserRole)
        if clip is not None:
            self.locate_menu(subject, clip).exec(self.viewport().mapToGlobal(pos))

    def _clicked(self, item, column) -> None:
        subject, clip = item.data(0, Qt.ItemDataRole.UserRole)
        if clip is not None:
            self.clipClicked.emit(subject, clip)
