"""The window's plain widgets, built one way: a titled group, a selectable label (plain text
unless asked for rich text, whose pieces the caller escapes), a label that elides, a named
button, a button with its key."""

from __future__ import annotations

from collections.abc import Callable

from PySide6 import QtCore, QtGui, QtWidgets


def group(title: str) -> tuple[QtWidgets.QGroupBox, QtWidgets.QVBoxLayout]:
    box = QtWidgets.QGroupBox(title)
    return box, QtWidgets.QVBoxLayout(box)


def label(text: str = "", *, wrap: bool = True, name: str = "",
          rich: bool = False) -> QtWidgets.QLabel:
    """A label the operator can select and copy from. Plain text shows every character as it
    is; ``rich``: HTML, every piece of text in it escaped (``html.escape``)."""
    widget = QtWidgets.QLabel(text)
    widget.setTextFormat(QtCore.Qt.TextFormat.RichText if rich
                         else QtCore.Qt.TextFormat.PlainText)
    widget.setWordWrap(wrap)
    widget.setTextInteractionFlags(QtCore.Qt.TextInteractionFlag.TextSelectableByMouse)
    if name:
        widget.setObjectName(name)
    return widget


class ElidedLabel(QtWidgets.QLabel):
    """One line of plain text cut with "…" to the width it is given; the whole text in its
    tooltip and in ``full_text``."""

    def __init__(self, name: str = "", parent: QtWidgets.QWidget | None = None):
        super().__init__(parent)
        self.setTextFormat(QtCore.Qt.TextFormat.PlainText)
        self.setSizePolicy(QtWidgets.QSizePolicy.Policy.Ignored,
                           QtWidgets.QSizePolicy.Policy.Preferred)
        self.full_text = ""
        if name:
            self.setObjectName(name)

    def set_full_text(self, text: str) -> None:
        self.full_text = text
        self.setToolTip(text)
        self._elide()

    def resizeEvent(self, event: QtGui.QResizeEvent) -> None:  # noqa: N802 (Qt)
        super().resizeEvent(event)
        self._elide()

    def _elide(self) -> None:
        self.setText(self.fontMetrics().elidedText(
            self.full_text, QtCore.Qt.TextElideMode.ElideRight, max(0, self.width())))


def button(text: str, name: str, slot: Callable[[], None]) -> QtWidgets.QPushButton:
    widget = QtWidgets.QPushButton(text)
    widget.setObjectName(name)
    widget.clicked.connect(slot)
    return widget


def shortcut_button(text: str, name: str, slot: Callable[[], None],
                    key: str) -> QtWidgets.QPushButton:
    """A button that its ``key`` presses too, the key shown on it."""
    sequence = QtGui.QKeySequence(key)
    widget = button(f"{text} ({sequence.toString(QtGui.QKeySequence.SequenceFormat.NativeText)})",
                    name, slot)
    widget.setShortcut(sequence)
    return widget
