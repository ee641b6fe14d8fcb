"""The work to run: "1. Protocol" (the protocol files, the chosen one described, its adjustable
fields) and "Operator" (the name and the note saved in every recording)."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from PySide6 import QtCore, QtWidgets

from app.gui import presenter as say
from app.gui.builders import button, label
from app.gui.protocol_choice import ProtocolChoice
from app.limits import MAX_NOTE_CHARS, MAX_OPERATOR_CHARS
from app.protocol import Protocol, ProtocolError, load_protocol


class ProtocolPanel(QtWidgets.QGroupBox):
    """``message(text, error=..., success=...)`` reports; ``on_chosen()`` follows the choice
    of another protocol (valid or not), ``on_adjusted()`` an accepted change of a field."""

    def __init__(self, protocols_dir: Path, *, message: Callable[..., None],
                 on_chosen: Callable[[], None], on_adjusted: Callable[[], None],
                 parent: QtWidgets.QWidget | None = None):
        super().__init__("1. Protocol", parent)
        self._dir = protocols_dir
        self._message, self._on_chosen, self._on_adjusted = message, on_chosen, on_adjusted
        self.choice = ProtocolChoice()
        layout = QtWidgets.QVBoxLayout(self)
        row = QtWidgets.QHBoxLayout()
        self.combo = QtWidgets.QComboBox()
        self.combo.setObjectName("protocol_combo")
        self.combo.currentIndexChanged.connect(self._select)
        row.addWidget(self.combo, 1)
        self.open_button = button("Open…", "open_protocol", self.ask)
        row.addWidget(self.open_button)
        layout.addLayout(row)
        self.info = label(name="protocol_info", rich=True)
        layout.addWidget(self.info)
        self.parameters = label(name="parameters")
        self.parameters.setStyleSheet("color: #444;")
        layout.addWidget(self.parameters)
        self.adjust_form = QtWidgets.QFormLayout()
        layout.addLayout(self.adjust_form)
        self.adjust_error = label(name="adjust_error")
        self.adjust_error.setStyleSheet("color: #b00000;")
        layout.addWidget(self.adjust_error)
        self.adjust_edits: dict[str, QtWidgets.QLineEdit] = {}

    @property
    def protocol(self) -> Protocol | None:
        """The chosen protocol with the operator's changes."""
        return self.choice.protocol

    def set_editable(self, editable: bool) -> None:
        for widget in (self.combo, self.open_button, *self.adjust_edits.values()):
            widget.setEnabled(editable)

    def load(self, chosen: Path | None) -> None:
        """Offer the folder's protocols and choose ``chosen`` (else the default); a refused
        ``chosen`` stays named in red above the form."""
        paths = sorted(self._dir.glob("*.toml")) if self._dir.is_dir() else []
        if not paths:
            self._message(f"no protocol files in {self._dir}", error=True)
        for path in paths:
            self._add_item(self.choice.add(path))
        refused = None if chosen is None else _refusal(chosen)
        if chosen is not None and refused is None:
            self._choose(chosen)
            return
        if self.choice.entries:
            self._show_index(self.choice.default_index())
        if refused is not None:  # named after the default is shown: the error stays in view
            self._message(f"protocol refused: {refused}", error=True)
            self.adjust_error.setText(say.refused_protocol(refused))

    def load_file(self, path: Path) -> bool:
        """Offer and choose a protocol file; a bad one is refused with its reason."""
        refused = _refusal(path)
        if refused is not None:
            self._message(f"protocol refused: {refused}", error=True)
            self.info.setText(say.refused_protocol_html(refused))
            return False
        self._choose(path)
        return True

    def _choose(self, path: Path) -> None:
        offered = len(self.choice.entries)
        index = self.choice.index_of(path)
        if len(self.choice.entries) > offered:  # a new file: into the list too
            self._add_item(index)
        self._show_index(index)

    @QtCore.Slot()
    def ask(self) -> None:
        path, _ = QtWidgets.QFileDialog.getOpenFileName(
            self, "Open a protocol", str(self._dir), "Protocols (*.toml)")
        if path:
            self.load_file(Path(path))

    def reload(self) -> None:
        """Read the chosen protocol's file again (it changed on disk) and show it."""
        self.choice.reload()
        self._show(self.choice.index)

    def _add_item(self, index: int) -> None:
        entry = self.choice.entries[index]
        self.combo.blockSignals(True)
        self.combo.addItem(entry.label, str(entry.path))
        self.combo.blockSignals(False)

    def _show_index(self, index: int) -> None:
        """Choose ``index`` in the list; shown even when it is the list's current one."""
        if index == self.combo.currentIndex():
            self._select(index)
        self.combo.setCurrentIndex(index)

    @QtCore.Slot(int)
    def _select(self, index: int) -> None:
        if not 0 <= index < len(self.choice.entries):
            return
        self.choice.select(index)
        self._show(index)

    def _show(self, index: int) -> None:
        """Describe the chosen entry and build its fields, then tell the window."""
        entry = self.choice.entries[index]
        for edit in self.adjust_edits.values():
            edit.deleteLater()
        while self.adjust_form.rowCount():
            self.adjust_form.removeRow(0)
        self.adjust_edits = {}
        self.adjust_error.setText("")
        p = entry.protocol
        if p is None:
            self.info.setText(say.invalid_protocol_html(entry.error))
            self.parameters.setText("")
            self._message(say.invalid_protocol_message(entry.path, entry.error), error=True)
        else:
            self._message(say.protocol_chosen(p), success=True)
            self.info.setText(say.protocol_html(p))
            self.parameters.setText(say.fixed_parameters(p))
            for adj in p.adjustable:
                edit = QtWidgets.QLineEdit(f"{getattr(p.parameters, adj.name):g}")
                edit.setObjectName(f"adjust_{adj.name}")
                edit.setToolTip(say.adjustable_tooltip(adj))
                edit.editingFinished.connect(self.apply_adjustments)
                self.adjust_edits[adj.name] = edit
                self.adjust_form.addRow(say.adjustable_label(adj), edit)
        self._on_chosen()

    @QtCore.Slot()
    def apply_adjustments(self) -> bool:
        """Check the adjustable fields at once; a bad entry is refused (reverted) with the
        reason. True when every field was accepted."""
        if self.choice.base is None or self.protocol is None:
            return False
        accepted = True
        for name, edit in self.adjust_edits.items():
            text = edit.text().strip()
            try:
                changed = self.choice.adjust(name, text)
            except ProtocolError as err:
                refused = say.adjustment_refused(name, text, str(err))
                self.adjust_error.setText(refused)
                self._message(refused, error=True)
                edit.setText(f"{getattr(self.protocol.parameters, name):g}")
                accepted = False
                continue
            if changed:
                self.adjust_error.setText("")
                self._message(say.adjustment_set(name, getattr(self.protocol.parameters, name)),
                              success=True)
                self.info.setText(say.protocol_html(self.protocol))  # the change marked
                self._on_adjusted()
        return accepted


def _refusal(path: Path) -> ProtocolError | None:
    """Why ``path`` is not a protocol (None: it is one)."""
    try:
        load_protocol(path)
    except ProtocolError as err:
        return err
    return None


class OperatorPanel(QtWidgets.QGroupBox):
    """Who runs the tests and a note on the run, saved in every recording."""

    def __init__(self, parent: QtWidgets.QWidget | None = None):
        super().__init__("Operator", parent)
        form = QtWidgets.QFormLayout(self)
        self.operator_edit = QtWidgets.QLineEdit()
        self.operator_edit.setObjectName("operator")
        self.operator_edit.setMaxLength(MAX_OPERATOR_CHARS)
        self.operator_edit.setPlaceholderText("your name (saved in every recording)")
        self.note_edit = QtWidgets.QLineEdit()
        self.note_edit.setObjectName("note")
        self.note_edit.setMaxLength(MAX_NOTE_CHARS)
        self.note_edit.setPlaceholderText("a note on this run (saved likewise)")
        form.addRow("name", self.operator_edit)
        form.addRow("note", self.note_edit)
        self.note_prompt = label(name="note_prompt")
        self.note_prompt.setStyleSheet("color: #b00000;")
        self.note_prompt.setVisible(False)
        form.addRow(self.note_prompt)
        self.note_edit.textEdited.connect(lambda _text: self.note_prompt.setVisible(False))

    def ask_note_again(self) -> bool:
        """The parameters changed: clear the note and ask for one (True when a note was
        cleared)."""
        had = bool(self.note)
        self.note_edit.clear()
        if had:  # (nothing to ask again of an empty note, as at start-up)
            self.note_edit.setPlaceholderText(say.NOTE_PROMPT)
        self.note_prompt.setText(say.NOTE_ASKED_AGAIN)
        self.note_prompt.setVisible(had)
        return had

    @property
    def operator(self) -> str:
        return self.operator_edit.text().strip()

    @property
    def note(self) -> str:
        return self.note_edit.text().strip()

    def set_editable(self, editable: bool) -> None:
        for edit in (self.operator_edit, self.note_edit):
            edit.setEnabled(editable)
