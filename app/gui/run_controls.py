""""3. Run": Start, Release, Abort, the simulated bench's manual release, and where the
recordings go."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from PySide6 import QtWidgets

from app.gui import presenter as say
from app.gui.builders import label, shortcut_button

START_KEY, RELEASE_KEY, ABORT_KEY = "F5", "F6", "Ctrl+."
"""Keys that no text field uses: they work wherever the focus is in the window."""


class RunControls(QtWidgets.QGroupBox):
    """The buttons call the window's ``start``, ``release`` and ``abort``."""

    def __init__(self, simulated: bool, out_root: Path, *, start: Callable[[], None],
                 release: Callable[[], None], abort: Callable[[], None],
                 parent: QtWidgets.QWidget | None = None):
        super().__init__("3. Run", parent)
        self._simulated = simulated
        layout = QtWidgets.QVBoxLayout(self)
        self.manual_release = QtWidgets.QCheckBox("release with the Release button")
        self.manual_release.setObjectName("manual_release")
        self.manual_release.setToolTip(
            "simulated bench: the operator holds until you press Release (the hold runs in "
            "real time); unchecked, the simulated operator lets go after the protocol's hold")
        self.manual_release.setVisible(simulated)
        layout.addWidget(self.manual_release)
        row = QtWidgets.QHBoxLayout()
        self.start_button = shortcut_button("Start", "start", start, START_KEY)
        self.start_button.setToolTip("zero, then wait for the displacement and the release, "
                                     "for each repetition of the protocol")
        self.release_button = shortcut_button("Release", "release", release, RELEASE_KEY)
        self.abort_button = shortcut_button("Abort", "abort", abort, ABORT_KEY)
        for b in (self.start_button, self.release_button, self.abort_button):
            row.addWidget(b)
        layout.addLayout(row)
        self.out_label = label(say.out_root_line(out_root), name="out_label")
        layout.addWidget(self.out_label)

    @property
    def by_hand(self) -> bool:
        """The simulated operator holds until the Release button (the box is checked)."""
        return self._simulated and self.manual_release.isChecked()
