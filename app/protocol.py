"""Protocol files: one bench configuration, its release procedure and its acceptance criterion.

A protocol is TOML data (nothing in it is executed); ``docs/protocols.md`` describes the keys.
Every mistake in a file raises ProtocolError with the file, the key and what was expected.
"""

from __future__ import annotations

import hashlib
import re
from collections.abc import Iterable
from dataclasses import dataclass, field, replace
from pathlib import Path

from analysis import Model, ParameterError, Parameters, SimulationError
from analysis.simulation import check_steps
from analysis.simulation_defaults import DEFAULT_RATE_HZ
from app.decay import MIN_TAIL_S
from app.limits import (
    MAX_DESCRIPTION_CHARS,
    MAX_NAME_CHARS,
    MAX_RELEASE_M,
    MAX_RELEASE_TIMEOUT_S,
    MAX_REPETITIONS,
    MAX_TITLE_CHARS,
    MIN_RELEASE_M,
)
from daq.adjustment import Adjustment, quantity
from daq.at_rest import BOUNDS as AT_REST_BOUNDS
from daq.at_rest import AtRestLimits
from daq.channels import KNOWN_CHANNELS
from daq.config_file import ConfigFileError, Table, load_toml
from daq.limits import MAX_DURATION_S
from daq.simulated import Operator
from daq.variability import BenchVariability, VariabilityError

SETTLING_CHART = "settling_times"
"""The report's figure of every protocol (``settling_times.png``): no protocol is named so,
since each protocol's own figure is ``NAME.png``."""

WINDOWS_RESERVED_NAMES = frozenset(
    ["CON", "PRN", "AUX", "NUL", *(f"{port}{n}" for port in ("COM", "LPT") for n in range(10))])
"""Names Windows keeps for devices, in any case and with any extension (``con.h5``): no file or
folder can have them, so no protocol is named so."""

HOLD_TOLERANCE = 0.1
"""``[release] tolerance_m`` by default, as a fraction of the release displacement (3 mm of the
paper's 30 mm): how far from it the operator may hold before letting go (the window's z1 gauge
is green within it; design studies with ``--protocol`` take it as the release's uncertainty)."""
MAX_HOLD_TOLERANCE = 0.5
"""The largest ``tolerance_m`` as a fraction of the displacement (a release of one sign)."""


PRETENSION_TOLERANCE = 0.025
"""``[pretension] tolerance`` by default: each corner within 2.5 % of its target at rest (0.5 N
of the lower corners' 20 N, 0.67 N of the upper 26.8 N with Table 1). The stiffness about the
equilibrium, (8 f_pt + 4 T_w) / l_o, then errs by at most about 2 % (the frequency by 1 %),
well inside a protocol's 10 % acceptance; and 0.5 N is 50 times a load cell's noise at rest."""
PRETENSION_TOLERANCE_BOUNDS = (0.005, 0.2)
"""Inclusive: at least 0.1 N on a 20 N corner (ten times a load cell's 0.01 N at rest), at most
a fifth of the target (beyond that the protocol's parameters no longer describe the bench)."""


class ProtocolError(ValueError):
    """A protocol file that cannot be used; the message names file and key."""


@dataclass(frozen=True)
class Adjustable:
    """A parameter the operator may change within limits (SI)."""

    name: str
    minimum: float
    maximum: float


@dataclass(frozen=True)
class Release:
    displacement_m: float = 0.03
    max_duration_s: float = 1200.0
    band: float = 0.05
    settle_margin_s: float = 30.0
    release_timeout_s: float = 120.0
    hold_s: float = 2.0
    """How long the simulated operator holds before letting go."""
    tolerance_m: float | None = None
    """How far from ``displacement_m`` the hold may be (m); None: HOLD_TOLERANCE of it."""

    @property
    def hold_tolerance_m(self) -> float:
        """``tolerance_m``, or HOLD_TOLERANCE of the displacement when the file gives none."""
        if self.tolerance_m is not None:
            return self.tolerance_m
        return HOLD_TOLERANCE * self.displacement_m


@dataclass(frozen=True)
class Acceptance:
    """Every criterion that is set must hold for a repetition to pass."""

    max_settling_time_s: float | None = None
    simulated_tolerance: float | None = None
    """Largest |measured - simulated| / simulated settling time."""
    reference_settling_time_s: float | None = None
    min_reduction: float | None = None
    """Smallest (reference - measured) / reference."""

    def describe(self) -> str:
        parts = []
        if self.max_settling_time_s is not None:
            parts.append(f"settling time < {self.max_settling_time_s:g} s")
        if self.simulated_tolerance is not None:
            parts.append(f"within {self.simulated_tolerance:.0%} of the simulated settling time")
        if self.min_reduction is not None:
            parts.append(f"at least {self.min_reduction:.0%} shorter than "
                         f"{self.reference_settling_time_s:g} s")
        return "; ".join(parts)


@dataclass(frozen=True)
class Protocol:
    name: str
    title: str
    model: Model
    parameters: Parameters
    repetitions: int
    release: Release
    acceptance: Acceptance
    required_sensors: tuple[str, ...]
    adjustable: tuple[Adjustable, ...] = ()
    variability: BenchVariability | None = None
    """How the simulated bench scatters between repetitions (``[variability]``); None: not."""
    at_rest: AtRestLimits = field(default_factory=AtRestLimits)
    """When the bench counts as at rest before each zero (``[at_rest]``)."""
    pretension_tolerance: float = PRETENSION_TOLERANCE
    """Largest |tension - target| / target of each corner at rest for the pre-run checklist
    (``[pretension] tolerance``; the targets: ``app.gui.presenter.pretension_targets``)."""
    description: str = ""
    path: str = ""
    text: str = field(default="", repr=False)
    changes: tuple[Adjustment, ...] = ()
    """The operator's changes from the file's values (``with_adjustments``), in the order of
    ``Parameters.names()``; empty: the protocol as its file says."""

    @property
    def sha256(self) -> str:
        """Of the protocol file's text (the changes are not in it: see ``changes``)."""
        return hashlib.sha256(self.text.encode()).hexdigest()

    @property
    def heading(self) -> str:
        """The title with the values used of the adjustable parameters, each change marked:
        ``TMD, Table 1 (m_a = 0.067 kg, k_a = 20 N/m (protocol: 12 N/m))``. Every title,
        heading and report names the protocol so."""
        if not self.adjustable:
            return self.title
        changed = {c.name: c.describe() for c in self.changes}
        parts = [changed.get(name) or
                 f"{name} = {quantity(getattr(self.parameters, name), Parameters.unit(name))}"
                 for name in _in_parameter_order(a.name for a in self.adjustable)]
        return f"{self.title} ({', '.join(parts)})"

    def with_adjustments(self, assignments: list[str]) -> Protocol:
        """The protocol with operator changes (``NAME=VALUE``), each within its limits."""
        if not assignments:
            return self
        limits = {a.name: a for a in self.adjustable}
        try:
            changed = Parameters().with_assignments(assignments).as_dict()
        except ParameterError as err:
            raise ProtocolError(f"{self.path}: {err}") from None
        values = {}
        for text in assignments:
            name = text.partition("=")[0].strip()
            limit = limits.get(name)
            if limit is None:
                allowed = ", ".join(limits) or "none"
                raise ProtocolError(
                    f"{self.path}: parameter {name!r} is not adjustable in this protocol "
                    f"(adjustable: {allowed})"
                )
            value = changed[name]
            if not limit.minimum <= value <= limit.maximum:
                raise ProtocolError(
                    f"{self.path}: {name} = {value:g} is outside the protocol's limits "
                    f"[{limit.minimum:g}, {limit.maximum:g}]"
                )
            values[name] = value
        parameters = self.parameters.replace(**values)
        try:
            _check_simulable(self.path, self.model, parameters, self.release,
                             "--set " + " ".join(assignments))
        except ConfigFileError as err:
            raise ProtocolError(str(err)) from None
        return replace(self, parameters=parameters, changes=self._changes_to(parameters))

    def _changes_to(self, parameters: Parameters) -> tuple[Adjustment, ...]:
        """How ``parameters`` differ from the file's values (adjustable ones only)."""
        in_file = {c.name: c.protocol_value for c in self.changes}
        changes = []
        for name in _in_parameter_order(a.name for a in self.adjustable):
            protocol_value = in_file.get(name, getattr(self.parameters, name))
            value = getattr(parameters, name)
            if value != protocol_value:
                changes.append(Adjustment(name, protocol_value, value, Parameters.unit(name)))
        return tuple(changes)


def _in_parameter_order(names: Iterable[str]) -> list[str]:
    chosen = set(names)
    return [name for name in Parameters.names() if name in chosen]


def _states_value(title: str, name: str) -> bool:
    """Whether ``title`` gives parameter ``name`` a number (``k_a = 12``, ``k_a: 12``)."""
    return re.search(rf"(?<![A-Za-z0-9_]){re.escape(name)}\s*[=:]?\s*[-+]?\.?\d",
                     title) is not None


def _line(table: Table, key: str, text: str, limit: int) -> str:
    """``text`` if it is one line of at most ``limit`` printable characters."""
    if len(text) > limit:
        table.fail(f"key 'protocol.{key}': {len(text)} characters, at most {limit}")
    if not text.isprintable():
        table.fail(f"key 'protocol.{key}': must be one line without control characters "
                   "(it becomes a heading of the report)")
    return text


def _check_simulable(path: Path | str, model: Model, parameters: Parameters, release: Release,
                     where: str) -> None:
    """Refuse parameters whose simulation (every repetition is compared with one) would be too
    stiff to compute; ``where`` says which values they are."""
    try:
        check_steps(model, parameters, release.displacement_m, 2 * release.max_duration_s,
                    DEFAULT_RATE_HZ)
    except SimulationError as err:
        raise ConfigFileError(f"{path}: {where}: cannot be simulated: {err}") from None


def _at_rest(root: Table) -> AtRestLimits:
    """The ``[at_rest]`` table (every key optional, each within ``daq.at_rest.BOUNDS``)."""
    if not root.has("at_rest"):
        return AtRestLimits()
    table = root.table("at_rest")
    defaults = AtRestLimits()
    values = {key: table.number(key, getattr(defaults, key), minimum=low, maximum=high)
              for key, (low, high) in AT_REST_BOUNDS.items()}
    table.finish()
    if values["max_wait_s"] < values["window_s"]:
        table.fail(f"[at_rest]: max_wait_s = {values['max_wait_s']:g} is shorter than window_s "
                   f"= {values['window_s']:g}: no window could ever be judged")
    return AtRestLimits(**{k: float(v) for k, v in values.items()})


def _pretension_tolerance(root: Table) -> float:
    """The ``[pretension]`` table's ``tolerance`` (optional, within the bounds)."""
    if not root.has("pretension"):
        return PRETENSION_TOLERANCE
    table = root.table("pretension")
    low, high = PRETENSION_TOLERANCE_BOUNDS
    tolerance = table.number("tolerance", PRETENSION_TOLERANCE, minimum=low, maximum=high)
    table.finish()
    return float(tolerance)


def load_protocol(path: Path | str) -> Protocol:
    """Read and validate one protocol file, refusing one that could never pass."""
    path = Path(path)
    try:
        data = load_toml(path)
        text = path.read_text(encoding="utf-8-sig")
        root = Table(path, "", data)
        head = root.table("protocol")
        name = head.string("name")
        if len(name) > MAX_NAME_CHARS:
            head.fail(f"key 'protocol.name': {len(name)} characters, at most {MAX_NAME_CHARS} "
                      "(it becomes part of the recordings' file names)")
        if not name.isascii() or not name.replace("_", "").replace("-", "").isalnum():
            head.fail(f"key 'protocol.name': {name!r} must be letters, digits, - and _ only")
        if name.startswith("-"):
            head.fail(f"key 'protocol.name': {name!r} must not start with '-' (its recordings' "
                      "file names would read as options to other programs: rm, tar, ...)")
        if name.split(".")[0].upper() in WINDOWS_RESERVED_NAMES:
            head.fail(f"key 'protocol.name': {name!r} is a device name on Windows (CON, PRN, "
                      "AUX, NUL, COM1-9, LPT1-9): no file or folder can be named so there")
        if name.casefold() == SETTLING_CHART:  # a case-insensitive disk too
            head.fail(f"key 'protocol.name': {name!r} is the name of a file of every report "
                      "(choose another)")
        description = head.string("description", "")
        if len(description) > MAX_DESCRIPTION_CHARS:
            head.fail(f"key 'protocol.description': {len(description)} characters, at most "
                      f"{MAX_DESCRIPTION_CHARS}")
        protocol = dict(
            name=name,
            title=_line(head, "title", head.string("title", name), MAX_TITLE_CHARS),
            description=description,
            model=Model(head.string("model", choices=[m.value for m in Model])),
            repetitions=head.integer("repetitions", 3, minimum=1, maximum=MAX_REPETITIONS),
        )
        model: Model = protocol["model"]
        head.finish()

        values: dict[str, float] = {}
        if root.has("parameters"):
            params_table = root.table("parameters")
            for key in params_table.data:
                if key not in Parameters.names():
                    params_table.fail(
                        f"unknown parameter 'parameters.{key}' (known: "
                        f"{', '.join(Parameters.names())})"
                    )
                if key not in model.parameter_names:
                    params_table.fail(f"'parameters.{key}': the {model.value} model does not "
                                      f"use it (it uses {', '.join(model.parameter_names)})")
                values[key] = params_table.number(key)
            params_table.finish()
        try:
            parameters = Parameters.from_mapping(values)
        except ParameterError as err:
            raise ConfigFileError(f"{path}: [parameters]: {err}") from None

        adjustable = []
        if root.has("adjustable"):
            adj = root.table("adjustable")
            for key in list(adj.data):
                if key not in model.parameter_names:
                    adj.fail(f"'adjustable.{key}': not a parameter of the {model.value} model "
                             f"(it uses {', '.join(model.parameter_names)})")
                limits = adj.table(key)
                low, high = limits.number("min"), limits.number("max")
                limits.finish()
                if low > high:
                    adj.fail(f"'adjustable.{key}': min {low:g} is greater than max {high:g} "
                             "(swap them)")
                if not low <= getattr(parameters, key) <= high:
                    adj.fail(f"'adjustable.{key}': the protocol's value "
                             f"{getattr(parameters, key):g} is outside [{low:g}, {high:g}]")
                adjustable.append(Adjustable(key, low, high))
            adj.finish()
        for a in adjustable:
            if _states_value(protocol["title"], a.name):
                head.fail(f"key 'protocol.title': gives the adjustable parameter {a.name} a "
                          "value, which an operator's change would make wrong; remove it (the "
                          "report and the recordings add the values used to the title)")

        rel = root.table("release")
        release = Release(
            displacement_m=rel.number("displacement_m", minimum=MIN_RELEASE_M,
                                      maximum=MAX_RELEASE_M),
            max_duration_s=rel.number("max_duration_s", 1200.0, exclusive_minimum=0.0,
                                      maximum=MAX_DURATION_S),
            band=rel.number("band", 0.05, exclusive_minimum=0.0, maximum=0.5),
            settle_margin_s=rel.number("settle_margin_s", 30.0, minimum=MIN_TAIL_S),
            release_timeout_s=rel.number("release_timeout_s", 120.0, exclusive_minimum=0.0,
                                         maximum=MAX_RELEASE_TIMEOUT_S),
            hold_s=rel.number("hold_s", 2.0, minimum=0.0),
            tolerance_m=rel.number("tolerance_m", None, exclusive_minimum=0.0),
        )
        if (release.tolerance_m is not None
                and release.tolerance_m > MAX_HOLD_TOLERANCE * release.displacement_m):
            rel.fail(f"[release]: tolerance_m = {release.tolerance_m:g} is more than "
                     f"{MAX_HOLD_TOLERANCE:.0%} of displacement_m = "
                     f"{release.displacement_m:g} (is it in mm?)")
        if release.settle_margin_s >= release.max_duration_s:
            rel.fail(f"[release]: settle_margin_s = {release.settle_margin_s:g} is not shorter "
                     f"than max_duration_s = {release.max_duration_s:g}: no run could be "
                     "called settled")
        lets_go = Operator(hold_s=release.hold_s).release_s
        if lets_go >= release.release_timeout_s:
            rel.fail(f"[release]: hold_s = {release.hold_s:g} lets the operator go {lets_go:g} s "
                     f"after the start, not before release_timeout_s = "
                     f"{release.release_timeout_s:g}: every run would time out")
        rel.finish()
        _check_simulable(path, model, parameters, release, "[parameters]")
        for a in adjustable:
            for end in (a.minimum, a.maximum):
                try:
                    corner = parameters.replace(**{a.name: end})
                except ParameterError as err:
                    raise ConfigFileError(f"{path}: 'adjustable.{a.name}': {err}") from None
                _check_simulable(path, model, corner, release, f"'adjustable.{a.name}' = {end:g}")

        variability = None
        if root.has("variability"):
            variability = BenchVariability.from_table(root.table("variability"),
                                                      name=f"protocol {name}")
            try:
                variability.check_release(release.displacement_m)
            except VariabilityError as err:
                root.fail(f"[variability]: {err}")

        at_rest = _at_rest(root)
        pretension_tolerance = _pretension_tolerance(root)

        sensors = root.table("sensors")
        required = sensors.raw("required", expected="a list of channel names")
        if not isinstance(required, list) or not required or not all(
            isinstance(s, str) for s in required
        ):
            sensors.fail("key 'sensors.required': expected a non-empty list of channel names")
        for s in required:
            if s not in KNOWN_CHANNELS:
                sensors.fail(f"key 'sensors.required': unknown channel {s!r} "
                             f"(known: {', '.join(KNOWN_CHANNELS)})")
        if "z1" not in required:
            sensors.fail("key 'sensors.required': z1 is always required")
        if "z2" in required and not protocol["model"].has_damper:
            sensors.fail("key 'sensors.required': z2 needs a damper (model is 'free')")
        sensors.finish()

        acc = root.table("acceptance")
        acceptance = Acceptance(
            max_settling_time_s=acc.number("max_settling_time_s", None, exclusive_minimum=0.0),
            simulated_tolerance=acc.number("simulated_tolerance", None, exclusive_minimum=0.0),
            reference_settling_time_s=acc.number("reference_settling_time_s", None,
                                                 exclusive_minimum=0.0),
            min_reduction=acc.number("min_reduction", None, exclusive_minimum=0.0, maximum=1.0),
        )
        if (acceptance.min_reduction is None) != (acceptance.reference_settling_time_s is None):
            acc.fail("[acceptance]: min_reduction and reference_settling_time_s go together")
        if not acceptance.describe():
            acc.fail("[acceptance]: set at least one of max_settling_time_s, "
                     "simulated_tolerance, min_reduction")
        acc.finish()
        root.finish()
    except ConfigFileError as err:
        raise ProtocolError(str(err)) from None
    return Protocol(
        parameters=parameters, release=release, acceptance=acceptance,
        required_sensors=tuple(required), adjustable=tuple(adjustable), variability=variability,
        at_rest=at_rest, pretension_tolerance=pretension_tolerance, path=str(path),
        text=text, **protocol,
    )
