"""The protocols the window offers, the one chosen and the operator's changes to it (no Qt)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from app.protocol import Protocol, ProtocolError, load_protocol

DEFAULT_PROTOCOL = "tmd"
"""The protocol chosen at start-up when the folder has it (else the first file)."""


@dataclass(frozen=True)
class ProtocolEntry:
    """One protocol file as read: its protocol, or why it is invalid."""

    path: Path
    protocol: Protocol | None
    error: str = ""

    @classmethod
    def read(cls, path: Path) -> ProtocolEntry:
        try:
            return cls(path, load_protocol(path))
        except ProtocolError as err:
            return cls(path, None, str(err))

    @property
    def label(self) -> str:
        """The entry in the list of protocols."""
        return self.path.stem if self.protocol else f"{self.path.stem} (invalid)"


class ProtocolChoice:
    """``entries`` in the order offered; ``protocol``: the chosen one with the operator's
    changes (None: none chosen, or the chosen file is invalid)."""

    def __init__(self) -> None:
        self.entries: list[ProtocolEntry] = []
        self.index = -1
        self.protocol: Protocol | None = None

    def add(self, path: Path) -> int:
        """Offer ``path`` (valid or not); its index."""
        self.entries.append(ProtocolEntry.read(path))
        return len(self.entries) - 1

    def index_of(self, path: Path) -> int:
        """The index of ``path``, offered now if it was not yet."""
        known = [e.path.resolve() for e in self.entries]
        return known.index(path.resolve()) if path.resolve() in known else self.add(path)

    def default_index(self) -> int:
        names = [e.path.stem for e in self.entries]
        return names.index(DEFAULT_PROTOCOL) if DEFAULT_PROTOCOL in names else 0

    def select(self, index: int) -> ProtocolEntry:
        """Choose entry ``index`` as its file says (the operator's changes are dropped)."""
        self.index = index
        entry = self.entries[index]
        self.protocol = entry.protocol
        return entry

    def reload(self) -> ProtocolEntry:
        """Read the chosen file again (it changed on disk) and choose it."""
        self.entries[self.index] = ProtocolEntry.read(self.entries[self.index].path)
        return self.select(self.index)

    @property
    def base(self) -> Protocol | None:
        """The chosen protocol as its file says."""
        return self.entries[self.index].protocol if 0 <= self.index < len(self.entries) else None

    def adjust(self, name: str, text: str) -> bool:
        """Set the adjustable parameter ``name`` from the operator's ``text``; False when the
        value is unchanged. Raises ProtocolError with the reason (without the file's name)
        when the value is refused; the other changes stay."""
        base, protocol = self.base, self.protocol
        assert base is not None and protocol is not None
        try:
            if float(text) == getattr(protocol.parameters, name):
                return False
        except ValueError:
            pass
        others = [f"{a.name}={getattr(protocol.parameters, a.name)!r}"
                  for a in protocol.adjustable if a.name != name]
        try:
            self.protocol = base.with_adjustments([*others, f"{name}={text}"])
        except ProtocolError as err:
            raise ProtocolError(str(err).removeprefix(f"{base.path}: ")) from None
        return True

    def assignments(self) -> list[str]:
        """The operator's changes to the chosen protocol, as ``run --set`` takes them."""
        base, protocol = self.base, self.protocol
        assert base is not None and protocol is not None
        return [f"{a.name}={getattr(protocol.parameters, a.name)!r}" for a in protocol.adjustable
                if getattr(protocol.parameters, a.name) != getattr(base.parameters, a.name)]
