"""The pre-run checklist as it stood at Start: each item's state and value, and whether the
operator started anyway. The window judges it from the idle monitor (``app.gui.presenter``);
headless ``run`` has no monitor and records what it can check. Every recording of the run
holds it (``/entry/checklist``), and so do report.md and summary.json."""

from __future__ import annotations

import enum
from dataclasses import dataclass

ITEMS = ("pretension", "lasers zeroed", "calibration", "at rest")
"""The items, in the order they are shown and recorded."""


class ItemState(enum.Enum):
    OK = "ok"
    NOT_OK = "not ok"
    NOT_CHECKED = "not checked"
    """Nothing could judge it (headless ``run``: no idle monitor reads the bench)."""


@dataclass(frozen=True)
class ChecklistItem:
    name: str
    """One of ``ITEMS``."""
    state: ItemState
    value: str
    """What was read, in words (``tension_3 21.40 N, +7.0 % of 20.00 N (within ±2.5 %)``)."""

    def describe(self) -> str:
        return f"{self.name}: {self.state.value} ({self.value})"

    def as_json(self) -> dict[str, str]:
        return {"name": self.name, "state": self.state.value, "value": self.value}


@dataclass(frozen=True)
class Checklist:
    items: tuple[ChecklistItem, ...]
    started_anyway: bool = False
    """The operator started with an item not ok (explicitly, in the window)."""

    @property
    def failed(self) -> tuple[ChecklistItem, ...]:
        """The items not ok (an item not checked is not among them)."""
        return tuple(i for i in self.items if i.state is ItemState.NOT_OK)

    @property
    def ok(self) -> bool:
        return not self.failed

    def describe(self) -> str:
        """One line for a report: every item, then whether the run started anyway."""
        said = "; ".join(i.describe() for i in self.items)
        if self.started_anyway:
            return f"{said}. Started anyway with {len(self.failed)} item(s) not ok."
        return f"{said}."

    def as_json(self) -> dict[str, object]:
        return {"items": [i.as_json() for i in self.items], "all_ok": self.ok,
                "started_anyway": self.started_anyway}
