"""An operator's change of one protocol parameter, stated the one way titles, reports and
recordings state it: ``k_a = 20 N/m (protocol: 12 N/m)``."""

from __future__ import annotations

from dataclasses import dataclass


def quantity(value: float, unit: str) -> str:
    """``12 N/m``; a dimensionless value (unit ``1``) without a unit."""
    return f"{value:g}" if unit in ("", "1") else f"{value:g} {unit}"


@dataclass(frozen=True)
class Adjustment:
    """Parameter ``name`` was ``value`` in the run where the protocol file says
    ``protocol_value`` (SI, ``unit`` as ``analysis.Parameters.unit``)."""

    name: str
    protocol_value: float
    value: float
    unit: str

    def describe(self) -> str:
        return (f"{self.name} = {quantity(self.value, self.unit)} "
                f"(protocol: {quantity(self.protocol_value, self.unit)})")

    def as_json(self) -> dict[str, object]:
        return {"name": self.name, "protocol_value": self.protocol_value, "value": self.value,
                "unit": self.unit}
