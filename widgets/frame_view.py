"""A view of one camera image with point overlays that can be selected and dragged.

Consumes a BGR (or grey) ``numpy`` image (H, W[, 3]) uint8 and points in OpenCV pixel
coordinates (x right, y down, origin at the centre of the top-left pixel); produces signals:

- ``pointClicked(index)`` — a point was clicked without moving it;
- ``pointDragged(index, x, y)`` — while a point is dragged (rate-limited by Qt's mouse events);
- ``pointMoved(index, x, y)`` — once, when a drag ends somewhere else than it started;
- ``selectionChanged()`` — the selected points changed (click, Ctrl+click, :meth:`set_selected`).

The wheel zooms around the mouse, the middle button (or the left button on the background)
pans, ``+``/``-`` zoom and ``F`` fits the image. Points keep their size on screen when zoomed.
A point's ``style`` is one of :data:`STYLES` (the track sources of ``pipeline.tracking.track_store``
plus ``candidate`` for unlabeled detections). Run ``python -m widgets.frame_view`` for a demo.

Public API (kept small; other tabs use it): :class:`FrameView` with ``set_image``,
``set_points``, ``points``, ``set_selected``, ``selected``, ``fit``, ``set_title``.
"""
from __future__ import annotations

import sys

import numpy as np
from PySide6.QtCore import QPointF, QRectF, Qt, Signal
from PySide6.QtGui import (
    QBrush,
    QColor,
    QFont,
    QImage,
    QKeyEvent,
    QMouseEvent,
    QPainter,
    QPainterPath,
    QPen,
    QPixmap,
    QWheelEvent,
)
from PySide6.QtWidgets import (
    QApplication,
    QGraphicsItem,
    QGraphicsPixmapItem,
    QGraphicsScene,
    QGraphicsSimpleTextItem,
    QGraphicsView,
    QWidget,
)

#: point styles: tracked = filled disc, manual = diamond, interpolated = dashed ring,
#: missing = cross (drawn where a position is known, e.g. the last one), candidate = square.
STYLES = ("tracked", "manual", "interpolated", "missing", "candidate")
_YELLOW = QColor("yellow")
RADIUS_PX = 6.0           # on screen, independent of zoom
ZOOM_STEP = 1.25


def _checked(image: np.ndarray) -> np.ndarray:
    array = np.ascontiguousarray(image)
    if array.dtype != np.uint8 or array.ndim not in (2, 3) or (
            array.ndim == 3 and array.shape[2] != 3):
        raise ValueError(f"expected an (H, W, 3) or (H, W) uint8 image, got {array.shape} "
                         f"{array.dtype}")
    return array


def _borrowed_qimage(array: np.ndarray) -> QImage:
    """A QImage over ``array``'s pixels (valid only while ``array`` lives and is unchanged)."""
    h, w = array.shape[:2]
    fmt = QImage.Format.Format_BGR888 if array.ndim == 3 else QImage.Format.Format_Grayscale8
    return QImage(array.data, w, h, array.strides[0], fmt)


def bgr_to_qimage(image: np.ndarray) -> QImage:
    """A QImage that owns a copy of the (H, W, 3) BGR or (H, W) grey uint8 ``image``."""
    return _borrowed_qimage(_checked(image)).copy()   # copy: owns its pixels


class PointItem(QGraphicsItem):
    """One overlay point: a marker shape of constant screen size, with an optional label."""

    def __init__(self, index: int) -> None:
        super().__init__()
        self.index = index
        self.color = QColor("yellow")
        self.style = "tracked"
        self.selected = False
        self._key = None                  # (rgba, style, label, selected) last configured
        self.setFlag(QGraphicsItem.GraphicsItemFlag.ItemIgnoresTransformations)
        self.setZValue(10)
        self.label = QGraphicsSimpleTextItem(self)
        self.label.setPos(RADIUS_PX + 2, -RADIUS_PX - 10)
        font = QFont()
        font.setPointSizeF(7.5)
        self.label.setFont(font)

    def boundingRect(self) -> QRectF:  # noqa: N802 (Qt API name)
        r = RADIUS_PX + 3
        return QRectF(-r, -r, 2 * r, 2 * r)

    def shape(self) -> QPainterPath:
        path = QPainterPath()
        path.addEllipse(self.boundingRect())
        return path

    def configure(self, color: QColor, style: str, label: str, selected: bool) -> None:
        """Set the look; does nothing (no repaint) when it is unchanged."""
        key = (color.rgba(), style, label, selected)
        if key == self._key:
            return
        self._key = key
        self.color, self.style, self.selected = color, style, selected
        if label != self.label.text():
            self.label.setText(label)
        self.label.setBrush(QBrush(color.lighter(130)))
        self.update()

    def paint(self, painter: QPainter, option, widget=None) -> None:
        r = RADIUS_PX
        painter.setRenderHint(QPainter.RenderHint.Antialiasing)
        outline = QPen(QColor("black"), 1.0)
        if self.style == "tracked":
            painter.setPen(outline)
            painter.setBrush(self.color)
            painter.drawEllipse(QPointF(0, 0), r * 0.7, r * 0.7)
        elif self.style == "manual":
            painter.setPen(QPen(QColor("white"), 1.5))
            painter.setBrush(self.color)
            painter.drawPolygon([QPointF(0, -r), QPointF(r, 0), QPointF(0, r), QPointF(-r, 0)])
        elif self.style == "interpolated":
            pen = QPen(self.color, 2.0, Qt.PenStyle.DashLine)
            painter.setPen(pen)
            painter.setBrush(Qt.BrushStyle.NoBrush)
            painter.drawEllipse(QPointF(0, 0), r * 0.8, r * 0.8)
        elif self.style == "missing":
            painter.setPen(QPen(self.color, 2.0))
            painter.drawLine(QPointF(-r * 0.7, -r * 0.7), QPointF(r * 0.7, r * 0.7))
            painter.drawLine(QPointF(-r * 0.7, r * 0.7), QPointF(r * 0.7, -r * 0.7))
        else:  # candidate
            painter.setPen(QPen(self.color, 1.5))
            painter.setBrush(Qt.BrushStyle.NoBrush)
            painter.drawRect(QRectF(-r * 0.7, -r * 0.7, r * 1.4, r * 1.4))
        if self.selected:
            painter.setPen(QPen(QColor("white"), 1.5, Qt.PenStyle.DotLine))
            painter.setBrush(Qt.BrushStyle.NoBrush)
            painter.drawEllipse(QPointF(0, 0), r + 2, r + 2)


class FrameView(QGraphicsView):
    """One camera image with selectable, draggable points (see the module docstring).

    Parameters
    ----------
    parent
        Qt parent.
    """

    pointClicked = Signal(int)
    pointDragged = Signal(int, float, float)
    pointMoved = Signal(int, float, float)
    selectionChanged = Signal()

    def __init__(self, parent: QWidget | None = None) -> None:
        super().__init__(parent)
        self.setScene(QGraphicsScene(self))
        self.setBackgroundBrush(QColor(40, 40, 40))
        self.setRenderHint(QPainter.RenderHint.SmoothPixmapTransform, False)
        self.setTransformationAnchor(QGraphicsView.ViewportAnchor.AnchorUnderMouse)
        self.setDragMode(QGraphicsView.DragMode.NoDrag)
        self.setFocusPolicy(Qt.FocusPolicy.StrongFocus)
        self._pixmap = QGraphicsPixmapItem()
        self._pixmap.setOffset(-0.5, -0.5)            # scene coordinates = OpenCV pixels
        self.scene().addItem(self._pixmap)
        self._title = QGraphicsSimpleTextItem()
        self._title.setFlag(QGraphicsItem.GraphicsItemFlag.ItemIgnoresTransformations)
        self._title.setBrush(QBrush(QColor("white")))
        self._title.setZValue(20)
        self.scene().addItem(self._title)
        self._items: list[PointItem] = []
        self._xy = np.zeros((0, 2))
        self._draggable = np.zeros(0, bool)
        self._selected: list[int] = []
        self._drag: tuple[int, QPointF, bool] | None = None   # (index, start, moved)
        self._pan: QPointF | None = None
        self._image_size: tuple[int, int] | None = None
        self._fitted = True

    # --- data in -------------------------------------------------------------------------
    def set_image(self, image: np.ndarray | None) -> None:
        """Show an (H, W, 3) BGR or (H, W) grey uint8 image (None: clear). Copies the pixels."""
        if image is None:
            self._pixmap.setPixmap(QPixmap())
            self._image_size = None
            return
        size = (int(image.shape[1]), int(image.shape[0]))
        array = _checked(image)
        # QPixmap.fromImage converts into the pixmap's own pixels: the QImage only borrows
        # ``array`` for the call, so no copy is made on the way.
        self._pixmap.setPixmap(QPixmap.fromImage(_borrowed_qimage(array)))
        if size != self._image_size:
            self._image_size = size
            self.scene().setSceneRect(QRectF(-0.5, -0.5, size[0], size[1]))
            self.fit()

    def set_points(self, xy: np.ndarray, *, colors=None, labels=None, styles=None,
                   draggable=True) -> None:
        """Show K points.

        Parameters
        ----------
        xy : (K, 2)
            Pixel positions; a row with NaN is not drawn (but keeps its index).
        colors : sequence of K colours (``"#rrggbb"``, names, QColor or (r, g, b) 0–255), optional
        labels : sequence of K strings, optional
        styles : sequence of K names from :data:`STYLES`, optional (default ``tracked``)
        draggable : bool or (K,) bool
            Which points may be dragged.
        """
        xy = np.asarray(xy, dtype=float).reshape(-1, 2)
        k = len(xy)
        while len(self._items) < k:
            item = PointItem(len(self._items))
            self.scene().addItem(item)
            self._items.append(item)
        for item in self._items[k:]:
            item.setVisible(False)
        self._xy = xy.copy()
        self._draggable = np.broadcast_to(np.asarray(draggable, bool), (k,)).copy()
        self._selected = [i for i in self._selected if i < k]
        for i in range(k):
            item = self._items[i]
            if not np.isfinite(xy[i]).all():
                item.setVisible(False)
                continue
            style = styles[i] if styles is not None else "tracked"
            if style not in STYLES:
                raise ValueError(f"point {i} has style {style!r}; expected one of {STYLES}")
            color = _qcolor(colors[i]) if colors is not None else _YELLOW
            item.configure(color, style, labels[i] if labels is not None else "",
                           i in self._selected)
            pos = QPointF(float(xy[i, 0]), float(xy[i, 1]))
            if item.pos() != pos:
                item.setPos(pos)
            if not item.isVisible():
                item.setVisible(True)

    def set_title(self, text: str) -> None:
        """A caption drawn in the image's top-left corner."""
        self._title.setText(text)
        self._title.setPos(0, 0)

    def set_selected(self, indices) -> None:
        """Select the points ``indices`` (others are deselected); emits ``selectionChanged``."""
        new = [int(i) for i in indices if 0 <= int(i) < len(self._xy)]
        if new != self._selected:
            self._selected = new
            for item in self._items:
                if item.selected != (item.index in new):
                    item.selected = item.index in new
                    item._key = None
                    item.update()
            self.selectionChanged.emit()

    # --- data out ------------------------------------------------------------------------
    def points(self) -> np.ndarray:
        """(K, 2) positions as shown (after drags)."""
        return self._xy.copy()

    def selected(self) -> list[int]:
        """Indices of the selected points, in the order they were selected."""
        return list(self._selected)

    def point_at(self, view_pos) -> int | None:
        """Index of the visible point under the viewport position ``view_pos``, or None."""
        for item in self.items(view_pos.toPoint() if hasattr(view_pos, "toPoint") else view_pos):
            if isinstance(item, PointItem) and item.isVisible():
                return item.index
        return None

    def view_position(self, index: int) -> QPointF:
        """Viewport position of point ``index`` (for tests and tooltips)."""
        return QPointF(self.mapFromScene(QPointF(*self._xy[index])))

    # --- zoom and pan --------------------------------------------------------------------
    def fit(self) -> None:
        """Zoom so that the whole image is visible."""
        if self._image_size is not None:
            self.fitInView(self.sceneRect(), Qt.AspectRatioMode.KeepAspectRatio)
            self._fitted = True

    def zoom(self, factor: float) -> None:
        self.scale(factor, factor)
        self._fitted = False

    def resizeEvent(self, event) -> None:  # noqa: N802 - Qt override
        super().resizeEvent(event)
        if self._fitted:
            self.fit()

    def wheelEvent(self, event: QWheelEvent) -> None:  # noqa: N802 - Qt override
        steps = event.angleDelta().y() / 120.0
        if steps:
            self.zoom(ZOOM_STEP ** steps)
        event.accept()

    def keyPressEvent(self, event: QKeyEvent) -> None:  # noqa: N802 - Qt override
        key = event.key()
        if key in (Qt.Key.Key_Plus, Qt.Key.Key_Equal):
            self.zoom(ZOOM_STEP)
        elif key == Qt.Key.Key_Minus:
            self.zoom(1 / ZOOM_STEP)
        elif key == Qt.Key.Key_F:
            self.fit()
        else:
            super().keyPressEvent(event)
            return
        event.accept()

    # --- mouse ---------------------------------------------------------------------------
    def mousePressEvent(self, event: QMouseEvent) -> None:  # noqa: N802 - Qt override
        pos = event.position()
        index = self.point_at(pos)
        if event.button() == Qt.MouseButton.LeftButton and index is not None:
            if event.modifiers() & Qt.KeyboardModifier.ControlModifier:
                chosen = [i for i in self._selected if i != index]
                self.set_selected(chosen if index in self._selected else chosen + [index])
            else:
                if index not in self._selected:
                    self.set_selected([index])
                self._drag = (index, self.mapToScene(pos.toPoint()), False)
            event.accept()
            return
        if event.button() in (Qt.MouseButton.MiddleButton, Qt.MouseButton.LeftButton):
            self._pan = pos
            self.viewport().setCursor(Qt.CursorShape.ClosedHandCursor)
            event.accept()
            return
        super().mousePressEvent(event)

    def mouseMoveEvent(self, event: QMouseEvent) -> None:  # noqa: N802 - Qt override
        pos = event.position()
        if self._drag is not None:
            index, start, _ = self._drag
            if not self._draggable[index]:
                return
            scene = self.mapToScene(pos.toPoint())
            moved = (scene - start).manhattanLength() > 0 or self._drag[2]
            self._drag = (index, start, moved)
            self._place(index, scene.x(), scene.y())
            self.pointDragged.emit(index, scene.x(), scene.y())
            return
        if self._pan is not None:
            delta = pos - self._pan
            self._pan = pos
            self.horizontalScrollBar().setValue(self.horizontalScrollBar().value() - int(delta.x()))
            self.verticalScrollBar().setValue(self.verticalScrollBar().value() - int(delta.y()))
            self._fitted = False
            return
        super().mouseMoveEvent(event)

    def mouseReleaseEvent(self, event: QMouseEvent) -> None:  # noqa: N802 - Qt override
        if self._drag is not None:
            index, _, moved = self._drag
            self._drag = None
            if moved:
                x, y = self._xy[index]
                self.pointMoved.emit(index, float(x), float(y))
            else:
                self.pointClicked.emit(index)
            return
        if self._pan is not None:
            self._pan = None
            self.viewport().unsetCursor()
            return
        super().mouseReleaseEvent(event)

    def _place(self, index: int, x: float, y: float) -> None:
        self._xy[index] = (x, y)
        self._items[index].setPos(x, y)


_NAMED: dict[str, QColor] = {}


def _qcolor(value) -> QColor:
    if isinstance(value, QColor):
        return value
    if isinstance(value, str):
        if value not in _NAMED:
            _NAMED[value] = QColor(value)
        return _NAMED[value]
    r, g, b = (int(v) for v in value[:3])
    return QColor(r, g, b)


def _demo() -> None:  # python -m widgets.frame_view


    app = QApplication.instance() or QApplication(sys.argv)
    rng = np.random.default_rng(0)
    image = (rng.random((480, 640, 3)) * 60).astype(np.uint8)
    xy = rng.uniform((100, 100), (540, 380), size=(12, 2))
    view = FrameView()
    view.set_image(image)
    view.set_title("synthetic frame")
    view.set_points(xy, colors=["#3080ff" if i % 2 else "#30d060" for i in range(12)],
                    labels=[f"m{i}" for i in range(12)],
                    styles=[STYLES[i % len(STYLES)] for i in range(12)])
    view.pointMoved.connect(lambda i, x, y: print(f"moved {i} to ({x:.1f}, {y:.1f})"))
    view.resize(800, 600)
    view.show()
    if "--grab" in sys.argv:
        app.processEvents()
        view.grab().save(sys.argv[sys.argv.index("--grab") + 1])
        return
    app.exec()


if __name__ == "__main__":
    _demo()
