"""Small reusable widgets: an R/A/S point editor, a 4x4 matrix table, a link box."""

from __future__ import annotations

import numpy as np
from PySide6.QtCore import Qt, Signal
from PySide6.QtWidgets import (
    QDoubleSpinBox,
    QGridLayout,
    QHBoxLayout,
    QHeaderView,
    QLabel,
    QLineEdit,
    QPushButton,
    QSlider,
    QSpinBox,
    QTableWidget,
    QTableWidgetItem,
    QWidget,
)

from navapp.session import LinkState, LinkStatus

__all__ = ["AxisControl", "LinkBox", "MatrixTable", "PointEditor", "link_colour", "number_box"]

_STEPS_PER_MM = 10  # sliders move in 0.1 mm steps


def number_box(
    low: float,
    high: float,
    value: float,
    step: float,
    suffix: str,
    tooltip: str = "",
    decimals: int | None = None,
) -> QSpinBox | QDoubleSpinBox:
    """A spin box for one setting: a QSpinBox when ``decimals`` is None, else a
    QDoubleSpinBox with that many decimals; range, start value, step, unit suffix
    (with its leading space) and tool tip set."""
    box = QSpinBox() if decimals is None else QDoubleSpinBox()
    if decimals is not None:
        box.setDecimals(decimals)
    box.setRange(low, high)
    box.setSingleStep(step)
    box.setSuffix(suffix)
    box.setValue(value)
    if tooltip:
        box.setToolTip(tooltip)
    return box


class AxisControl(QWidget):
    """One coordinate (mm) as a slider and a spin box kept in step."""

    edited = Signal(float)

    def __init__(self, label: str, parent: QWidget | None = None) -> None:
        super().__init__(parent)
        layout = QHBoxLayout(self)
        layout.setContentsMargins(0, 0, 0, 0)
        self.label = QLabel(label)
        self.label.setMinimumWidth(14)
        self.slider = QSlider(Qt.Orientation.Horizontal)
        self.spin = QDoubleSpinBox()
        self.spin.setDecimals(1)
        self.spin.setSingleStep(0.5)
        self.spin.setSuffix(" mm")
        self.spin.setKeyboardTracking(False)
        self.spin.setMinimumWidth(92)
        layout.addWidget(self.label)
        layout.addWidget(self.slider, 1)
        layout.addWidget(self.spin)
        self.set_range(-250.0, 250.0)
        self.slider.valueChanged.connect(self._from_slider)
        self.spin.valueChanged.connect(self._from_spin)

    def set_range(self, low: float, high: float) -> None:
        low, high = float(min(low, high)), float(max(low, high))
        for w in (self.slider, self.spin):
            w.blockSignals(True)
        self.spin.setRange(low, high)
        self.slider.setRange(round(low * _STEPS_PER_MM), round(high * _STEPS_PER_MM))
        for w in (self.slider, self.spin):
            w.blockSignals(False)

    def value(self) -> float:
        return float(self.spin.value())

    def set_value(self, value: float) -> None:
        """Show ``value`` without emitting :attr:`edited`."""
        for w in (self.slider, self.spin):
            w.blockSignals(True)
        self.spin.setValue(float(value))
        self.slider.setValue(round(float(value) * _STEPS_PER_MM))
        for w in (self.slider, self.spin):
            w.blockSignals(False)

    def _from_slider(self, steps: int) -> None:
        self.spin.blockSignals(True)
        self.spin.setValue(steps / _STEPS_PER_MM)
        self.spin.blockSignals(False)
        self.edited.emit(steps / _STEPS_PER_MM)

    def _from_spin(self, value: float) -> None:
        self.slider.blockSignals(True)
        self.slider.setValue(round(value * _STEPS_PER_MM))
        self.slider.blockSignals(False)
        self.edited.emit(float(value))


class PointEditor(QWidget):
    """A RAS point (mm) as three :class:`AxisControl` rows (R, A, S).

    Editing one row changes only that coordinate: the other two keep the full
    precision of the point last shown (the spin boxes show 0.1 mm).
    """

    edited = Signal(object)  # np.ndarray (3,) RAS

    def __init__(self, parent: QWidget | None = None) -> None:
        super().__init__(parent)
        layout = QGridLayout(self)
        layout.setContentsMargins(0, 0, 0, 0)
        self.axes = [AxisControl(name) for name in ("R", "A", "S")]
        self._ras = np.zeros(3)
        for row, axis in enumerate(self.axes):
            layout.addWidget(axis, row, 0)
            axis.edited.connect(lambda value, i=row: self._emit(i, value))

    def ras(self) -> np.ndarray:
        """The point shown, full precision (as last set or edited)."""
        return self._ras.copy()

    def set_ras(self, ras) -> None:
        self._ras = np.array(ras, dtype=np.float64).reshape(3)
        for axis, value in zip(self.axes, self._ras, strict=True):
            axis.set_value(value)

    def set_ranges(self, low_ras, high_ras) -> None:
        for axis, lo, hi in zip(self.axes, low_ras, high_ras, strict=True):
            axis.set_range(lo, hi)

    def _emit(self, index: int, value: float) -> None:
        self._ras[index] = value
        self.edited.emit(self._ras.copy())


class MatrixTable(QTableWidget):
    """A 4x4 matrix shown (and optionally edited) as a table."""

    def __init__(self, editable: bool = False, parent: QWidget | None = None) -> None:
        super().__init__(4, 4, parent)
        self.horizontalHeader().setSectionResizeMode(QHeaderView.ResizeMode.Stretch)
        self.verticalHeader().setSectionResizeMode(QHeaderView.ResizeMode.Stretch)
        self.horizontalHeader().setVisible(False)
        self.verticalHeader().setVisible(False)
        self.setMaximumHeight(118)
        self._editable = editable
        self._digits = 12 if editable else 4
        self.set_matrix(np.eye(4))
        if not editable:
            self.setEditTriggers(QTableWidget.EditTrigger.NoEditTriggers)

    def set_matrix(self, matrix) -> None:
        m = np.asarray(matrix, dtype=np.float64)
        for r in range(4):
            for c in range(4):
                value = m[r, c]
                # An editable table is read back when sent: keep full precision there.
                text = f"{value:.{self._digits}g}" if abs(value) >= 1e-9 else "0"
                item = QTableWidgetItem(text)
                item.setTextAlignment(Qt.AlignmentFlag.AlignCenter)
                self.setItem(r, c, item)

    def clear_matrix(self) -> None:
        for r in range(4):
            for c in range(4):
                self.setItem(r, c, QTableWidgetItem("-"))

    def matrix(self) -> np.ndarray:
        """The values in the table; raises ValueError naming the cell that is not a number."""
        m = np.zeros((4, 4))
        for r in range(4):
            for c in range(4):
                item = self.item(r, c)
                text = item.text() if item is not None else ""
                try:
                    m[r, c] = float(text)
                except ValueError as exc:
                    raise ValueError(
                        f"row {r + 1}, column {c + 1}: {text!r} is not a number"
                    ) from exc
        return m


def link_colour(state: LinkState) -> str:
    return {
        LinkState.CONNECTED: "#1b8a3a",
        LinkState.CONNECTING: "#b07800",
        LinkState.STALE: "#b07800",
        LinkState.ERROR: "#c0392b",
        LinkState.DISCONNECTED: "#6b6b6b",
    }[state]


class LinkBox(QWidget):
    """Host, port, connect/disconnect and the link state of one OpenIGTLink peer."""

    connect_requested = Signal(str, int)
    disconnect_requested = Signal()

    def __init__(self, title: str, default_port: int, parent: QWidget | None = None) -> None:
        super().__init__(parent)
        grid = QGridLayout(self)
        grid.setContentsMargins(0, 0, 0, 0)
        self.title = QLabel(f"<b>{title}</b>")
        self.host = QLineEdit("127.0.0.1")
        self.port = QSpinBox()
        self.port.setRange(1, 65535)
        self.port.setValue(default_port)
        self.button = QPushButton("Connect")
        self.state = QLabel()
        grid.addWidget(self.title, 0, 0, 1, 2)
        grid.addWidget(self.state, 0, 2, 1, 2)
        grid.addWidget(QLabel("Host"), 1, 0)
        grid.addWidget(self.host, 1, 1)
        grid.addWidget(QLabel("Port"), 1, 2)
        grid.addWidget(self.port, 1, 3)
        grid.addWidget(self.button, 2, 0, 1, 4)
        self._connected = False
        self.button.clicked.connect(self._clicked)
        self.show_status(LinkStatus(port=default_port))

    def _clicked(self) -> None:
        if self._connected:
            self.disconnect_requested.emit()
        else:
            self.connect_requested.emit(self.host.text().strip(), int(self.port.value()))

    def show_status(self, status: LinkStatus) -> None:
        self._connected = status.state in (
            LinkState.CONNECTED,
            LinkState.CONNECTING,
            LinkState.STALE,
        )
        self.button.setText("Disconnect" if self._connected else "Connect")
        self.host.setEnabled(not self._connected)
        self.port.setEnabled(not self._connected)
        text = status.state.value + (f": {status.message}" if status.message else "")
        self.state.setText(f"<span style='color:{link_colour(status.state)}'>&#9679; {text}</span>")
        self.state.setToolTip(status.label)
