"""The window's plain widgets, built one way: a titled group, a selectable label, a named
button."""

from __future__ import annotations

from collections.abc import Callable

from PySide6 import QtCore, QtWidgets


def group(title: str) -> tuple[QtWidgets.QGroupBox, QtWidgets.QVBoxLayout]:
    box = QtWidgets.QGroupBox(title)
    return box, QtWidgets.QVBoxLayout(box)


def label(text: str = "", *, wrap: bool = True, name: str = "") -> QtWidgets.QLabel:
    """A label the operator can select and copy from."""
    widget = QtWidgets.QLabel(text)
    widget.setWordWrap(wrap)
    widget.setTextInteractionFlags(QtCore.Qt.TextInteractionFlag.TextSelectableByMouse)
    if name:
        widget.setObjectName(name)
    return widget


def button(text: str, name: str, slot: Callable[[], None]) -> QtWidgets.QPushButton:
    widget = QtWidgets.QPushButton(text)
    widget.setObjectName(name)
    widget.clicked.connect(slot)
    return widget
