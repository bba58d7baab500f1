"""The landmark editor: a frame with its 68 points on a ``QGraphicsView``.

The view draws an :class:`~curator_gui.model.session.EditorSession` and turns
mouse gestures into session calls; it holds no editing state of its own beyond
the gesture in progress.  Colours follow the paper's Fig. 1: upper-face points
red, lower-face green, the three shared points blue (``IBUG68.region(i)``).
Annotations are filled dots on solid lines; tracked fits are hollow dots on
dashed lines; suggestions are hollow squares on dotted lines.
"""

from __future__ import annotations

import numpy as np
from PySide6.QtCore import QPoint, QPointF, QRect, QRectF, QSize, Qt, Signal
from PySide6.QtGui import QBrush, QColor, QImage, QPainter, QPainterPath, QPen, QPixmap
from PySide6.QtWidgets import (
    QGraphicsItem,
    QGraphicsPathItem,
    QGraphicsPixmapItem,
    QGraphicsRectItem,
    QGraphicsScene,
    QGraphicsSimpleTextItem,
    QGraphicsView,
    QRubberBand,
    QStyleOptionGraphicsItem,
)

from aamcore.markup import IBUG68
from curator_gui.model.session import ANNOTATION, SUGGESTION, TRACKED, transform_about_centre

#: Fig. 1 colours, chosen bright enough to read on skin and on a dark background.
REGION_COLOURS = {
    "upper": QColor(255, 59, 48),  # red
    "lower": QColor(52, 199, 89),  # green
    "shared": QColor(10, 132, 255),  # blue
}
SELECTED_COLOUR = QColor(255, 214, 10)  # yellow ring: visible over all three region colours
MIXED_LINE_COLOUR = QColor(230, 230, 230)  # a jaw line joining the upper and lower parts
POINT_RADIUS = 4.0  # screen pixels, whatever the zoom
HIT_RADIUS = 8.0  # grab tolerance, screen pixels
MIN_SCALE, MAX_SCALE = 0.1, 60.0


def qimage_from_rgb(frame: np.ndarray) -> QImage:
    """A QImage that owns a copy of an (H, W, 3) uint8 RGB frame."""
    frame = np.ascontiguousarray(frame)
    h, w, _ = frame.shape
    return QImage(frame.data, w, h, 3 * w, QImage.Format.Format_RGB888).copy()


def line_region(i: int, j: int) -> str:
    """The colour group of the line i-j: its points' region, the non-shared one, or "mixed"."""
    a, b = IBUG68.region(int(i)), IBUG68.region(int(j))
    if a == b:
        return a
    if "shared" in (a, b):
        return b if a == "shared" else a
    return "mixed"


class PointItem(QGraphicsItem):
    """One landmark, drawn at a fixed screen size (it ignores the view's zoom)."""

    def __init__(self, index: int):
        super().__init__()
        self.index = index
        self.region = IBUG68.region(index)
        self.colour = REGION_COLOURS[self.region]
        self.kind = ANNOTATION
        self.selected = False
        self.hovered = False
        self.setFlag(QGraphicsItem.GraphicsItemFlag.ItemIgnoresTransformations, True)
        self.setAcceptHoverEvents(True)
        self.setZValue(2)
        self.setToolTip(IBUG68.label(index))

    def boundingRect(self) -> QRectF:
        r = HIT_RADIUS + 2
        return QRectF(-r, -r, 2 * r, 2 * r)

    def shape(self) -> QPainterPath:
        p = QPainterPath()
        p.addEllipse(QPointF(0, 0), HIT_RADIUS, HIT_RADIUS)
        return p

    def paint(self, painter: QPainter, option: QStyleOptionGraphicsItem, widget=None) -> None:
        painter.setRenderHint(QPainter.RenderHint.Antialiasing, True)
        r = POINT_RADIUS + (1.5 if self.hovered else 0.0)
        if self.selected:
            painter.setPen(QPen(SELECTED_COLOUR, 2.0))
            painter.setBrush(Qt.BrushStyle.NoBrush)
            painter.drawEllipse(QPointF(0, 0), r + 3.0, r + 3.0)
        if self.kind == ANNOTATION:
            # A thin dark rim keeps a filled dot readable on any skin tone.
            painter.setPen(QPen(QColor(0, 0, 0, 200), 1.0))
            painter.setBrush(QBrush(self.colour))
            painter.drawEllipse(QPointF(0, 0), r, r)
        else:
            painter.setPen(QPen(QColor(0, 0, 0, 120), 3.0))
            painter.setBrush(Qt.BrushStyle.NoBrush)
            rect = QRectF(-r, -r, 2 * r, 2 * r)
            draw = painter.drawRect if self.kind == SUGGESTION else painter.drawEllipse
            draw(rect)
            painter.setPen(QPen(self.colour, 1.8))
            draw(rect)

    # Hover shows the point's name in the status bar (the view relays it).
    def hoverEnterEvent(self, event) -> None:
        self.hovered = True
        self.update()
        view = self._view()
        if view is not None:
            view.pointHovered.emit(self.index)

    def hoverLeaveEvent(self, event) -> None:
        self.hovered = False
        self.update()
        view = self._view()
        if view is not None:
            view.pointHovered.emit(-1)

    def _view(self):
        scene = self.scene()
        views = scene.views() if scene is not None else []
        return views[0] if views else None


class LandmarkView(QGraphicsView):
    """The frame and its landmarks; drag, box-select, zoom and pan.

    Parameters
    ----------
    session : EditorSession
        What is shown and edited.
    frame_source : callable
        ``frame_source(key) -> (H, W, 3) uint8 RGB``; may raise ``AamError``.

    Signals
    -------
    pointHovered(int)
        Index of the point under the cursor, -1 when none.
    """

    pointHovered = Signal(int)

    def __init__(self, session, frame_source, parent=None):
        super().__init__(parent)
        self.session = session
        self.frame_source = frame_source
        self.setScene(QGraphicsScene(self))
        self.setRenderHint(QPainter.RenderHint.Antialiasing, True)
        self.setRenderHint(QPainter.RenderHint.SmoothPixmapTransform, False)  # see the pixels when zoomed
        self.setTransformationAnchor(QGraphicsView.ViewportAnchor.AnchorUnderMouse)
        self.setResizeAnchor(QGraphicsView.ViewportAnchor.AnchorViewCenter)
        self.setViewportUpdateMode(QGraphicsView.ViewportUpdateMode.SmartViewportUpdate)
        self.setBackgroundBrush(QColor(38, 38, 42))
        self.setMouseTracking(True)
        self.setFocusPolicy(Qt.FocusPolicy.StrongFocus)
        self.setMinimumSize(320, 240)
        # Pan with the middle / right button instead: scroll bars only eat room around the face.
        self.setHorizontalScrollBarPolicy(Qt.ScrollBarPolicy.ScrollBarAlwaysOff)
        self.setVerticalScrollBarPolicy(Qt.ScrollBarPolicy.ScrollBarAlwaysOff)

        self._pixmap = QGraphicsPixmapItem()
        # Pixel (0, 0) is centred on scene (0, 0) (ARCHITECTURE.md conventions).
        self._pixmap.setOffset(-0.5, -0.5)
        self._pixmap.setZValue(0)
        self.scene().addItem(self._pixmap)
        self._lines = {}
        for group in ("upper", "lower", "shared", "mixed"):
            item = QGraphicsPathItem()
            item.setZValue(1)
            self.scene().addItem(item)
            self._lines[group] = item
        self._line_groups = {g: [] for g in self._lines}
        for i, j in IBUG68.lines:
            self._line_groups[line_region(i, j)].append((int(i), int(j)))
        self._points = [PointItem(i) for i in range(IBUG68.n_points)]
        self._numbers = []
        for p in self._points:
            self.scene().addItem(p)
            # A child of an untransformed item: a fixed screen offset from its point.
            label = QGraphicsSimpleTextItem(str(IBUG68.number(p.index)), p)
            label.setBrush(QColor(255, 255, 255))
            label.setPen(QPen(QColor(0, 0, 0, 190), 0.6))
            f = label.font()
            f.setPointSizeF(7.5)
            f.setBold(True)
            label.setFont(f)
            label.setPos(5, -15)
            label.setVisible(False)
            self._numbers.append(label)
        self.numbers_visible = False

        # The scale / rotate handle of a selection: a square off the top-right corner of its
        # bounding box (screen-sized whatever the zoom); dragging it scales and rotates the
        # selection about its centre.
        self._handle = QGraphicsRectItem(-5, -5, 10, 10)
        self._handle.setFlag(QGraphicsItem.GraphicsItemFlag.ItemIgnoresTransformations, True)
        self._handle.setBrush(QColor(255, 214, 10))
        self._handle.setPen(QPen(QColor(0, 0, 0), 1))
        self._handle.setZValue(3)
        self._handle.setToolTip("Drag to scale and rotate the selection about its centre")
        self._handle.setVisible(False)
        self.scene().addItem(self._handle)
        self._turn = None  # (indices, centre, start vector, original positions) while dragging the handle

        self._rubber = QRubberBand(QRubberBand.Shape.Rectangle, self.viewport())
        self._drag = None  # (indices, start scene pos, original positions, moved) while dragging points
        self._drag_key = None  # the frame the drag started on
        self._band = None  # (origin viewport pos, modifiers) while box-selecting
        self._pan = None  # last viewport pos while panning
        self._fitted_clip = None
        self._image_size = None
        self._pending_fit = False
        self._auto_fit = True  # refit on resize until the user zooms or pans
        self._had_points = False

        ev = session.events
        ev.frame_changed.connect(self._on_frame)
        ev.points_changed.connect(self._on_points)
        ev.selection_changed.connect(self._on_selection)
        ev.request.connect(self._on_request)
        if session.key is not None:
            self._on_frame(session.key)
            self._on_points(False)


    def sizeHint(self) -> QSize:
        # Small, whatever the frame: QGraphicsView asks for its scene's size, and the step's
        # scroll area gives it that, so a 480x480 frame made the Landmarks step scroll at
        # 1024x700 and pushed "Next frame to check" below the fold. The view fits the face to
        # whatever room it gets (Fit).
        return QSize(400, 240)
    def detach(self) -> None:
        """Stop listening to the session (before the view is deleted: a suggestion that
        arrives later must not reach deleted items)."""
        ev = self.session.events
        for event, f in ((ev.frame_changed, self._on_frame), (ev.points_changed, self._on_points),
                         (ev.selection_changed, self._on_selection), (ev.request, self._on_request)):
            try:
                event.disconnect(f)
            except ValueError:
                pass

    # ------------------------------------------------------------------ drawing the session
    def _on_frame(self, key) -> None:
        if self._drag is not None:
            self.cancel_gesture()  # a drag never carries over to another frame
        try:
            frame = self.frame_source(key)
        except Exception as e:  # a broken clip shows an empty frame and a dialog
            from aamcore.errors import AamError

            self._pixmap.setPixmap(QPixmap())
            self.session.events.error.emit(e if isinstance(e, AamError) else AamError(f"{key}: {e}"))
            return
        self._pixmap.setPixmap(QPixmap.fromImage(qimage_from_rgb(frame)))
        h, w = frame.shape[:2]
        self._image_size = (w, h)
        # The margin lets a face at the image border be centred when zoomed in.
        self.scene().setSceneRect(QRectF(-0.5 - w * 0.5, -0.5 - h * 0.5, w * 2.0, h * 2.0))
        clip = (key[0], key[1])
        if clip != self._fitted_clip:
            self._fitted_clip = clip
            self._pending_fit = True

    def _on_points(self, live: bool) -> None:
        doc = self.session.doc
        pts = doc.points
        visible = pts is not None
        if visible and not self._had_points and self._auto_fit:
            self._pending_fit = True  # points appeared (a suggestion, a copy): frame the face
        self._had_points = visible
        for item in self._points:
            item.setVisible(visible)
        for item in self._lines.values():
            item.setVisible(visible)
        if not visible:
            if self._pending_fit:
                self._pending_fit = False
                self.fit_to_face()
            return
        for item, (x, y) in zip(self._points, pts, strict=True):
            if item.kind != doc.kind:
                item.kind = doc.kind
                item.update()
            item.setPos(float(x), float(y))
        style = {TRACKED: Qt.PenStyle.DashLine, SUGGESTION: Qt.PenStyle.DotLine}.get(doc.kind, Qt.PenStyle.SolidLine)
        for group, item in self._lines.items():
            path = QPainterPath()
            for i, j in self._line_groups[group]:
                path.moveTo(float(pts[i, 0]), float(pts[i, 1]))
                path.lineTo(float(pts[j, 0]), float(pts[j, 1]))
            colour = QColor(REGION_COLOURS.get(group, MIXED_LINE_COLOUR))
            colour.setAlpha(210)
            pen = QPen(colour, 1.4, style)
            pen.setCosmetic(True)  # constant width on screen whatever the zoom
            item.setPen(pen)
            item.setPath(path)
        self._on_selection()
        # The point under the cursor moved (a drag, an undo): the status bar's position follows.
        hovered = next((item.index for item in self._points if item.hovered), None)
        if hovered is not None:
            self.pointHovered.emit(hovered)
        if self._pending_fit:
            self._pending_fit = False
            self.fit_to_face()

    def _on_selection(self) -> None:
        sel = self.session.doc.selection
        for item in self._points:
            s = item.index in sel
            if s != item.selected:
                item.selected = s
                item.update()
        self._place_handle()

    def _place_handle(self) -> None:
        pts, sel = self.session.doc.points, sorted(self.session.doc.selection)
        if pts is None or len(sel) < 2:
            self._handle.setVisible(False)
            return
        q = pts[sel]
        lo, hi = q.min(0), q.max(0)
        # a little off the corner, so that it never covers a point
        pad = 6.0 / max(self.scale_factor(), 1e-6)
        self._handle.setPos(float(hi[0] + pad), float(lo[1] - pad))
        self._handle.setVisible(True)

    def handle_viewport_pos(self):
        """Where the scale / rotate handle is, in viewport coordinates (None when hidden)."""
        if not self._handle.isVisible():
            return None
        return self.mapFromScene(self._handle.pos())

    def _on_request(self, name: str) -> None:
        if name == "fit":
            self.fit_to_face()
        elif name == "zoom_in":
            self.zoom(1.25)
        elif name == "zoom_out":
            self.zoom(0.8)
        elif name == "numbers":
            self.numbers_visible = not self.numbers_visible
            for label in self._numbers:
                label.setVisible(self.numbers_visible)

    # ------------------------------------------------------------------ view control
    def fit_to_face(self) -> None:
        """Zoom so that the face (the points, or the whole frame if none) fills the view."""
        pts = self.session.doc.points
        if pts is not None:
            lo, hi = pts.min(axis=0), pts.max(axis=0)
            size = max(hi[0] - lo[0], hi[1] - lo[1], 10.0)
            m = 0.22 * size
            rect = QRectF(lo[0] - m, lo[1] - m, hi[0] - lo[0] + 2 * m, hi[1] - lo[1] + 2 * m)
        elif self._image_size is not None:
            w, h = self._image_size
            rect = QRectF(-0.5, -0.5, w, h)
        else:
            return
        self.fitInView(rect, Qt.AspectRatioMode.KeepAspectRatio)
        self._auto_fit = True

    def zoom(self, factor: float) -> None:
        """Zoom by ``factor`` (clamped to a sensible range)."""
        s = self.transform().m11()
        factor = min(max(s * factor, MIN_SCALE), MAX_SCALE) / s
        self.scale(factor, factor)
        self._auto_fit = False

    def scale_factor(self) -> float:
        return self.transform().m11()

    def wheelEvent(self, event) -> None:
        self.zoom(1.0015 ** event.angleDelta().y())
        event.accept()

    # ------------------------------------------------------------------ geometry helpers
    def point_at(self, viewport_pos: QPoint) -> int:
        """Index of the point under a viewport position, or -1."""
        if self.session.doc.points is None:
            return -1
        for item in self.items(viewport_pos):
            if isinstance(item, PointItem):
                return item.index
        return -1

    def viewport_pos_of(self, index: int) -> QPoint:
        """Where point ``index`` is drawn, in viewport coordinates (for tests and scripts)."""
        x, y = self.session.doc.points[index]
        return self.mapFromScene(QPointF(float(x), float(y)))

    # ------------------------------------------------------------------ mouse gestures
    def mousePressEvent(self, event) -> None:
        pos = event.position().toPoint()
        button, mods = event.button(), event.modifiers()
        if button in (Qt.MouseButton.MiddleButton, Qt.MouseButton.RightButton):
            self._pan = pos
            self._auto_fit = False
            self.viewport().setCursor(Qt.CursorShape.ClosedHandCursor)
            event.accept()
            return
        if button != Qt.MouseButton.LeftButton:
            return super().mousePressEvent(event)
        self.setFocus()
        s = self.session
        if self._handle.isVisible() and not (mods & Qt.KeyboardModifier.ControlModifier):
            hp = self.mapFromScene(self._handle.pos())
            if abs(hp.x() - pos.x()) <= 7 and abs(hp.y() - pos.y()) <= 7:
                idx = sorted(s.doc.selection)
                orig = s.doc.points[idx].copy()
                c = orig.mean(0)
                p = self.mapToScene(pos)
                self._turn = (idx, c, np.array([p.x(), p.y()]) - c, orig, s.key)
                event.accept()
                return
        i = self.point_at(pos)
        if i >= 0:
            if mods & Qt.KeyboardModifier.ControlModifier:
                s.select([i], add=True)  # Ctrl+click toggles, no drag
            else:
                if i not in s.doc.selection:
                    s.select([i], add=bool(mods & Qt.KeyboardModifier.ShiftModifier))
                idx = sorted(s.doc.selection)
                self._drag = (idx, self.mapToScene(pos), s.doc.points[idx].copy(), False)
                self._drag_key = s.key
            event.accept()
            return
        self._band = (pos, mods)
        self._rubber.setGeometry(QRect(pos, QSize()))
        self._rubber.show()
        event.accept()

    def mouseMoveEvent(self, event) -> None:
        pos = event.position().toPoint()
        # Gestures follow our own state, not event.buttons(): robust to synthetic events.
        if self._pan is not None:
            d = pos - self._pan
            self._pan = pos
            self.horizontalScrollBar().setValue(self.horizontalScrollBar().value() - d.x())
            self.verticalScrollBar().setValue(self.verticalScrollBar().value() - d.y())
            event.accept()
            return
        if self._turn is not None:
            self.session.preview_move(self._turn[0], self._turned(pos))
            event.accept()
            return
        if self._drag is not None:
            idx, start, orig, _ = self._drag
            p = self.mapToScene(pos)
            delta = np.array([p.x() - start.x(), p.y() - start.y()])
            self._drag = (idx, start, orig, True)
            self.session.preview_move(idx, orig + delta)
            event.accept()
            return
        if self._band is not None:
            self._rubber.setGeometry(QRect(self._band[0], pos).normalized())
            event.accept()
            return
        super().mouseMoveEvent(event)

    def mouseReleaseEvent(self, event) -> None:
        pos = event.position().toPoint()
        if self._pan is not None and event.button() in (Qt.MouseButton.MiddleButton, Qt.MouseButton.RightButton):
            self._pan = None
            self.viewport().unsetCursor()
            event.accept()
            return
        if self._turn is not None:
            idx, key = self._turn[0], self._turn[4]
            after = self._turned(pos)
            self._turn = None
            if self.session.key == key:
                self.session.move_points(idx, after)  # one command, saved now
            event.accept()
            return
        if self._drag is not None:
            idx, start, orig, moved = self._drag
            self._drag = None
            if self.session.key != self._drag_key:
                event.accept()  # the frame changed under the drag: it belonged to the other frame
                return
            p = self.mapToScene(pos)
            delta = np.array([p.x() - start.x(), p.y() - start.y()])
            if moved or np.any(delta != 0):
                self.session.move_points(idx, orig + delta)  # one command, saved now
            event.accept()
            return
        if self._band is not None:
            origin, mods = self._band
            self._band = None
            self._rubber.hide()
            rect = QRect(origin, pos).normalized()
            add = bool(mods & (Qt.KeyboardModifier.ShiftModifier | Qt.KeyboardModifier.ControlModifier))
            if rect.width() < 3 and rect.height() < 3:
                if not add:
                    self.session.clear_selection()  # a click on the image clears the selection
            else:
                self.session.select(self.points_in(rect), add=add)
            event.accept()
            return
        super().mouseReleaseEvent(event)

    def _turned(self, pos) -> np.ndarray:
        """The selection scaled and rotated so that the handle follows the cursor."""
        idx, c, v0, orig, _ = self._turn
        p = self.mapToScene(pos)
        v = np.array([p.x(), p.y()]) - c
        n0, n = np.linalg.norm(v0), np.linalg.norm(v)
        if n0 < 1e-6 or n < 1e-6:
            return orig
        angle = np.arctan2(v[1], v[0]) - np.arctan2(v0[1], v0[0])
        return transform_about_centre(orig, n / n0, angle)

    def mouseDoubleClickEvent(self, event) -> None:
        i = self.point_at(event.position().toPoint())
        if event.button() == Qt.MouseButton.LeftButton and i >= 0:
            self._drag = None
            self.session.select_part_of(i)  # the whole jaw, mouth, eye... in one gesture
            event.accept()
            return
        super().mouseDoubleClickEvent(event)

    def points_in(self, viewport_rect: QRect) -> list:
        """Indices of the points inside a viewport rectangle."""
        pts = self.session.doc.points
        if pts is None:
            return []
        area = self.mapToScene(viewport_rect).boundingRect()
        x0, y0, x1, y1 = area.left(), area.top(), area.right(), area.bottom()
        inside = (pts[:, 0] >= x0) & (pts[:, 0] <= x1) & (pts[:, 1] >= y0) & (pts[:, 1] <= y1)
        return [int(i) for i in np.flatnonzero(inside)]

    def cancel_gesture(self) -> bool:
        """Drop a drag or box-selection in progress (Esc); True if there was one."""
        if self._drag is not None or self._turn is not None:
            self._drag = self._turn = None
            self.session.cancel_preview()
            return True
        if self._band is not None:
            self._band = None
            self._rubber.hide()
            return True
        return False

    def keyPressEvent(self, event) -> None:
        if event.key() == Qt.Key.Key_Escape and self.cancel_gesture():
            event.accept()
            return
        if event.text() == "?":
            # "?" is Shift+/ on most layouts; some key maps do not match it to the "?" shortcut.
            self.session.request("help")
            event.accept()
            return
        super().keyPressEvent(event)

    def resizeEvent(self, event) -> None:
        super().resizeEvent(event)
        # Until the user zooms or pans, keep the face fitted as the window changes size.
        if self._auto_fit:
            self.fit_to_face()
