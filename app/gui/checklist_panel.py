""""Before Start": the pre-run checklist (pretension, lasers zeroed, calibration, at rest),
each item green or red with its whole value (wrapped to the panel's width), and the "start
anyway" box that a Start with a red item needs. The window judges the items
(``app.gui.presenter.window_checklist``); this shows them."""

from __future__ import annotations

import dataclasses

from PySide6 import QtCore, QtWidgets

from app.gui import presenter as say
from app.gui.builders import label
from daq.checklist import ITEMS, Checklist


class ChecklistPanel(QtWidgets.QGroupBox):
    def __init__(self, parent: QtWidgets.QWidget | None = None):
        super().__init__("Before Start", parent)
        layout = QtWidgets.QVBoxLayout(self)
        layout.setSpacing(2)
        self.unavailable = QtWidgets.QLabel()
        self.unavailable.setObjectName("checklist_unavailable")
        self.unavailable.setWordWrap(True)
        self.unavailable.hide()
        layout.addWidget(self.unavailable)
        self.items: dict[str, QtWidgets.QLabel] = {}
        for name in ITEMS:
            item = label(name=f"checklist_{name.replace(' ', '_')}")
            item.setContentsMargins(4, 1, 4, 1)
            layout.addWidget(item)
            self.items[name] = item
        self.start_anyway = QtWidgets.QCheckBox(say.START_ANYWAY)
        self.start_anyway.setObjectName("start_anyway")
        self.start_anyway.setToolTip("Start with an item not ok; every recording of the run, "
                                     "report.md and summary.json say so")
        layout.addWidget(self.start_anyway, 0, QtCore.Qt.AlignmentFlag.AlignLeft)  # its box
        # and words are where it is clicked
        self.checklist: Checklist | None = None

    def show_checklist(self, checklist: Checklist) -> None:
        """Each item's text and colour (restyled only on a change)."""
        self.checklist = checklist
        self._show_items(True)
        for item in checklist.items:
            widget = self.items[item.name]
            widget.setText(say.checklist_text(item))
            colour = say.checklist_colour(item)
            if widget.property("colour") != colour:
                widget.setProperty("colour", colour)
                widget.setStyleSheet(f"background: {colour};")

    def show_unavailable(self, why: str) -> None:
        """No checklist (review only, no protocol): ``why`` instead of empty rows and a box."""
        self.checklist = None
        self.unavailable.setText(why)
        self._show_items(False)

    def _show_items(self, shown: bool) -> None:
        for widget in (*self.items.values(), self.start_anyway):
            widget.setVisible(shown)
        self.unavailable.setVisible(not shown)

    def at_start(self, checklist: Checklist) -> Checklist:
        """``checklist`` with whether the operator starts anyway (the box ticked with an item
        not ok)."""
        return dataclasses.replace(checklist, started_anyway=(
            self.start_anyway.isChecked() and not checklist.ok))

    def set_editable(self, editable: bool) -> None:
        self.start_anyway.setEnabled(editable)
