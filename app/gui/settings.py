"""What the window remembers between sessions (``QSettings`` in an INI file): the operator's
name, the last protocol, the window's geometry and the output folder. Tests and screenshots pass
no file and nothing is remembered; ``cdpr-bench gui`` passes the user's (``user_settings_file``).
"""

from __future__ import annotations

from pathlib import Path

from PySide6 import QtCore

OPERATOR, PROTOCOL, GEOMETRY, OUT_ROOT = "operator", "protocol", "geometry", "out_root"


def user_settings_file() -> Path:
    """The user's settings of the window, e.g. ``~/.config/cdpr-bench/gui.ini`` on Linux."""
    folder = QtCore.QStandardPaths.writableLocation(
        QtCore.QStandardPaths.StandardLocation.GenericConfigLocation)
    return Path(folder) / "cdpr-bench" / "gui.ini"


class WindowSettings:
    """The remembered values, each None when there is none (or no file)."""

    def __init__(self, path: Path | None):
        self.path = path
        self._qt = None if path is None else QtCore.QSettings(
            str(path), QtCore.QSettings.Format.IniFormat)

    def _text(self, key: str) -> str | None:
        value = None if self._qt is None else self._qt.value(key)
        return value if isinstance(value, str) and value else None

    @property
    def operator(self) -> str | None:
        return self._text(OPERATOR)

    @property
    def protocol(self) -> Path | None:
        """The last protocol file, when it still exists."""
        text = self._text(PROTOCOL)
        return Path(text) if text and Path(text).is_file() else None

    @property
    def out_root(self) -> Path | None:
        text = self._text(OUT_ROOT)
        return Path(text) if text else None

    @property
    def geometry(self) -> QtCore.QByteArray | None:
        value = None if self._qt is None else self._qt.value(GEOMETRY)
        return value if isinstance(value, QtCore.QByteArray) and not value.isEmpty() else None

    def save(self, *, operator: str, protocol: Path | None, out_root: Path,
             geometry: QtCore.QByteArray) -> None:
        """Remember these (nothing without a file); ``protocol`` None: the last one stays."""
        if self._qt is None:
            return
        self._qt.setValue(OPERATOR, operator)
        if protocol is not None:  # an invalid choice leaves the last good one remembered
            self._qt.setValue(PROTOCOL, str(Path(protocol).resolve()))
        self._qt.setValue(OUT_ROOT, str(Path(out_root).resolve()))
        self._qt.setValue(GEOMETRY, geometry)
        self._qt.sync()
