"""Identification from recordings: each run's decay with its known settings, one joint fit of the
shared parameters (``analysis.identification``), optionally each run alone, and a figure of the
runs beside the fitted model. What ``cdpr-bench identify`` computes, callable from a script."""

from __future__ import annotations

from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from analysis import ParameterError, Parameters, simulate
from analysis.identification import (
    DecayRecord,
    FitCostError,
    FitFailedError,
    Identification,
    TensionCheck,
    check_cost,
    identify,
    tension_check,
    unidentifiable,
)
from analysis.identification_budget import MAX_EVALUATIONS
from app.decay import recorded_decay
from app.errors import UsageError
from app.plots import RepetitionCurves, plot_repetitions
from app.recording_files import collect_recordings, unique_labels
from daq.reader import open_recording, validate_recording
from daq.variability import BenchTruth


@dataclass(frozen=True)
class RecordedDecays:
    """The runs of some recordings, ready for identification, by run name (a unique label of
    the file's path)."""

    records: list[DecayRecord]
    load_cells: dict[str, TensionCheck]
    """k_c and f_pt from tension against displacement, for runs with the lower load cells."""
    bench_truth: dict[str, BenchTruth]
    """What a simulated bench really used, for runs it recorded."""


@dataclass(frozen=True)
class IdentificationRun:
    """One identification over recordings: the joint fit, and each run alone if asked."""

    decays: RecordedDecays
    fit: tuple[str, ...]
    """The parameters fitted (the default fit less those no recording can show)."""
    joint: Identification
    per_run: list[tuple[DecayRecord, Identification]]
    not_fitted: dict[str, str]
    """Parameters of the default fit left out because no recording can show them, and why."""

    @property
    def between_runs(self) -> dict[str, dict[str, float]] | None:
        """The scatter of the separate fits (:func:`between_runs`); None for fewer than two."""
        return between_runs(self.per_run, self.fit) if len(self.per_run) > 1 else None

    @property
    def warnings(self) -> tuple[str, ...]:
        """The joint fit's warnings, then one per parameter whose separate fits disagree beyond
        their standard errors (:func:`disagreement`)."""
        spread = self.between_runs or {}
        return self.joint.warnings + tuple(
            disagreement(name, self.joint, s) for name, s in spread.items()
            if not s["consistent"])

    @property
    def converged(self) -> bool:
        """The joint fit and every separate fit converged."""
        return self.joint.success and all(one.success for _, one in self.per_run)


def load_decays(paths: Iterable[Path], fit: Sequence[str], fixes: Sequence[str] = (), *,
                f_pt_from_load_cells: bool = False) -> RecordedDecays:
    """Decay records for identification from the recordings in ``paths`` (files or folders):
    known settings from each file, the fitted ones from Table 1, ``fixes`` (``NAME=VALUE``)
    for all; with ``f_pt_from_load_cells`` each run's f_pt from its own tension check. Every
    file that cannot be used is named at once (UsageError), before any fitting."""
    files = collect_recordings(paths)
    if not files:
        raise UsageError("no recordings found")
    verdicts = [validate_recording(path) for path in files]
    bad = [f"{v.path} ({v.verdict})" for v in verdicts if not v.ok]
    if bad:
        raise UsageError(f"{len(bad)} of {len(files)} recordings cannot be used: "
                         + "; ".join(bad))
    table1 = Parameters()
    names = unique_labels(files)
    records, checks, truths, no_release = [], {}, {}, []
    for path in files:
        name = names[path]
        with open_recording(path) as rec:
            decay = recorded_decay(rec)
            if decay is None:
                no_release.append(str(path))
                continue
            try:
                settings = rec.parameters.replace(
                    **{n: getattr(table1, n) for n in fit}).with_assignments(list(fixes))
            except ParameterError as err:
                raise UsageError(str(err)) from err
            lower = [n for n in ("tension_3", "tension_4") if n in rec.channel_names]
            if lower:
                tension = np.mean([rec.signal(n)[rec.release_index:] for n in lower], axis=0)
                try:
                    checks[name] = tension_check(decay.t, decay.z1 - decay.z_eq, tension,
                                                 settings.l_o)
                except ParameterError as err:
                    raise UsageError(f"{path}: {err}") from err
            if f_pt_from_load_cells:
                if name not in checks:
                    raise UsageError(f"{path}: --f-pt-from-load-cells needs the lower load "
                                     "cells (tension_3, tension_4), and this run has none")
                try:
                    settings = settings.replace(f_pt=checks[name].f_pt)
                except ParameterError as err:
                    raise UsageError(f"{path}: the load cells' f_pt: {err}") from err
            truth = rec.bench_truth
            if truth is not None:
                truths[name] = truth
            records.append(DecayRecord(rec.model, settings, decay.t, decay.z1, decay.z2, name))
    if no_release:
        raise UsageError(f"no release in {len(no_release)} recordings: {', '.join(no_release)}")
    return RecordedDecays(records, checks, truths)


def identify_recordings(paths: Iterable[Path], fit: Sequence[str], fixes: Sequence[str] = (),
                        *, f_pt_from_load_cells: bool = False, per_run: bool = False,
                        drop_unidentifiable: bool = False, plot: Path | None = None,
                        note: Callable[[str], None] | None = None,
                        max_evaluations: int = MAX_EVALUATIONS) -> IdentificationRun:
    """Fit ``fit`` jointly to the recordings in ``paths`` (see :func:`load_decays` for the
    settings of each run); with ``per_run`` also each run alone.

    ``drop_unidentifiable`` leaves out, and tells ``note`` about, the parameters of ``fit``
    that no recording can show, and fits each run alone (``per_run``) to those of ``fit`` its
    own configuration shows; otherwise fitting one is a UsageError, as it is when one run
    alone cannot show it. With ``plot`` (a new file) each run is drawn beside the model with
    the fitted values. Each fit (the joint one, each run alone) has the budget
    ``max_evaluations`` (:func:`analysis.identification.identify`); one that exceeds it or
    ends with a parameter on its bound raises FitFailedError naming the fit and the ``fixes``.
    """
    fit = tuple(fit)
    decays = load_decays(paths, fit, fixes, f_pt_from_load_cells=f_pt_from_load_cells)
    hidden = unidentifiable(decays.records, fit) if drop_unidentifiable else {}
    for name, why in hidden.items():
        if note is not None:
            note(f"not fitting {name} ({why})")
    fit = tuple(n for n in fit if n not in hidden)
    _refuse_unidentifiable(decays.records, fit, "these recordings")
    alone_fits = {}
    for rec in decays.records if per_run else ():
        own = unidentifiable([rec], fit) if drop_unidentifiable else {}
        alone_fits[rec.name] = tuple(n for n in fit if n not in own)
        _refuse_unidentifiable([rec], alone_fits[rec.name], f"{rec.name} alone (--per-run)")
    try:
        check_cost(decays.records, fit, max_evaluations=max_evaluations)
    except FitCostError as err:
        raise UsageError(str(err)) from err

    def fitted(records: list[DecayRecord], names: tuple[str, ...], which: str) -> Identification:
        try:
            return identify(records, names, max_evaluations=max_evaluations)
        except FitFailedError as err:
            fixed = f"; set by --fix: {' '.join(fixes)}" if fixes else ""
            raise FitFailedError(f"{which} {err}{fixed}", err.evaluations, err.steps) from None

    joint = fitted(decays.records, fit, "the joint fit")
    alone = [(rec, fitted([rec], alone_fits[rec.name], f"{rec.name} alone"))
             for rec in decays.records if per_run]
    if plot is not None:
        _plot_fit(plot, decays.records, joint)
    return IdentificationRun(decays, fit, joint, alone, hidden)


CONSISTENCY_P = 1e-3
"""Separate fits whose scatter is this improbable under their own standard errors disagree."""


def between_runs(fits: list[tuple[DecayRecord, Identification]],
                 fit: Sequence[str]) -> dict[str, dict[str, float]]:
    """For each parameter of ``fit`` that two or more separate fits of the runs estimated: the
    mean, the sample SD between them, the standard error of that mean (SD / sqrt(n)), n, and
    whether the fits agree within their own standard errors (``consistent``: the chi-squared
    of their scatter about their weighted mean, ``chi2`` with ``n - 1`` degrees of freedom,
    is below its ``1 - CONSISTENCY_P`` point; True when a standard error is undefined). The SD
    includes the parameters' drift from run to run, which one joint fit cannot show."""
    from scipy.stats import chi2 as chi_squared

    out = {}
    for n in fit:
        shown = [one for _, one in fits if n in one.values]
        if len(shown) < 2:
            continue
        values = np.array([one.values[n] for one in shown])
        errors = np.array([one.stderr[n] for one in shown])
        sd = float(np.std(values, ddof=1))
        stats = {"mean": float(values.mean()), "sd": sd, "sem": sd / np.sqrt(values.size),
                 "n": values.size, "chi2": float("nan"), "consistent": True}
        if np.all(np.isfinite(errors) & (errors > 0)):
            weights = errors**-2.0
            centre = float(weights @ values / weights.sum())
            stats["chi2"] = float(weights @ (values - centre) ** 2)
            stats["consistent"] = bool(
                stats["chi2"] <= chi_squared.isf(CONSISTENCY_P, values.size - 1))
        out[n] = stats
    return out


def disagreement(name: str, joint: Identification, spread: dict[str, float]) -> str:
    """The warning for a parameter whose separate fits disagree beyond their errors."""
    return (f"the runs alone disagree on {name} beyond their standard errors (chi-squared "
            f"{spread['chi2']:.3g} for {spread['n'] - 1} degrees of freedom): between-run SD "
            f"{spread['sd']:.3g} against the joint fit's ± {joint.stderr[name]:.2g}; the "
            f"parameter drifts between runs or the model misses something: quote the mean of "
            f"the runs with its standard error {spread['sem']:.2g}, not the joint ± "
            "(docs/identification.md)")


def _refuse_unidentifiable(records: list[DecayRecord], fit: tuple[str, ...], which: str) -> None:
    """UsageError naming every fitted parameter no record can show, and why."""
    hidden = unidentifiable(records, fit)
    if hidden:
        raise UsageError("; ".join(f"--fit {n}: not identifiable from {which} ({why})"
                                   for n, why in hidden.items()))


def _plot_fit(path: Path, records: list[DecayRecord], fitted: Identification) -> None:
    rows = []
    for rec in records:
        p = rec.parameters.replace(**fitted.values)
        model = simulate(rec.model, p, z1_0=float(rec.z1[0]),
                         z2_0=None if rec.z2 is None else float(rec.z2[0]),
                         duration=rec.t[-1], rate=1 / (rec.t[1] - rec.t[0]))
        rows.append(RepetitionCurves(rec.name, rec.t, rec.z1, rec.z2, model.z1,
                                     0.05 * abs(float(rec.z1[0]))))
    plot_repetitions(path, "measured and identified model", rows)
