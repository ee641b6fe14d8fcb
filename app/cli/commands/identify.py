"""``cdpr-bench identify``: one joint fit of k_c, b_c, mu, b_a, C_em across recordings."""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

from analysis import ParameterError, Parameters, simulate
from analysis.identification import (
    FITTABLE,
    DecayRecord,
    Identification,
    identify,
    tension_check,
    unidentifiable,
)
from app.cli.commands.analyze import collect, labels
from app.cli.option_types import output_path
from app.decay import recorded_decay
from app.errors import EXIT_FAILED, EXIT_OK, UsageError
from app.outputs import PLOT_FORMATS, check_new_file
from app.plots import RepetitionCurves, plot_repetitions
from daq.reader import open_recording, validate_recording


def register(commands: argparse._SubParsersAction) -> None:
    p = commands.add_parser(
        "identify",
        help="fit k_c, b_c, mu, b_a, C_em jointly to recorded decays",
        description=(
            "One joint least-squares fit across recordings: the fitted parameters are shared, "
            "each run keeps its own known settings (model, m_a, k_a, R_l, ...) from its "
            "metadata, and each run has nuisance values (the states of its one-second windows, "
            "a zero offset per laser). Multiple shooting over short windows avoids the "
            "non-convexity of fitting a whole 1200 s record; the fitted parameters start from "
            "Table 1. Reports each value with its standard error, the correlation matrix, the "
            "RMS residual per run, warnings where the data cannot separate parameters, and, "
            "where load cells were recorded, k_c and f_pt from tension against displacement."
        ),
        epilog=("example: cdpr-bench identify free.h5 tmd.h5 etmd_5.h5 etmd_100.h5 "
                "--fit k_c,b_c,mu,b_a,C_em --json"),
    )
    p.add_argument("paths", nargs="+", type=Path, metavar="PATH")
    p.add_argument("--fit", default=None, metavar="NAMES",
                   help=f"comma-separated parameters to fit (default {','.join(FITTABLE)}, "
                        "less those fixed with --fix or that no recording can show)")
    p.add_argument("--fix", action="append", default=[], metavar="NAME=VALUE",
                   help="set a parameter for every run (SI) instead of its metadata value")
    p.add_argument("--f-pt-from-load-cells", action="store_true",
                   help="use each run's pretension as its lower load cells measured it (tension "
                        "against elongation) instead of the metadata's f_pt: the pretension "
                        "drifts between runs, and a wrong f_pt biases k_c")
    p.add_argument("--per-run", action="store_true",
                   help="also fit each run alone and report the parameters' scatter between "
                        "runs (mean, SD, standard error of the mean)")
    p.add_argument("--plot", type=output_path, default=None, metavar="FILE.png",
                   help="draw each run beside the fitted model into a new file (.png, .pdf, "
                        ".svg, ...; never overwritten)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(run=run)


def load_records(paths: list[Path], fit: tuple[str, ...], fixes: list[str],
                 f_pt_from_load_cells: bool = False, drop_hidden: bool = False):
    """Decay records for identification: known settings from each file, fitted ones from
    Table 1, ``--fix`` values for all; with ``f_pt_from_load_cells`` each run's f_pt from its
    own tension check. Also the load-cell checks and any simulated bench's truth, by run (runs
    are named by a unique label of their path). Every file that cannot be used is named at once,
    before any fitting."""
    files = collect(paths)
    if not files:
        raise UsageError("no recordings found")
    verdicts = [validate_recording(path) for path in files]
    bad = [f"{v.path} ({v.verdict})" for v in verdicts if not v.ok]
    if bad:
        raise UsageError(f"{len(bad)} of {len(files)} recordings cannot be used: "
                         + "; ".join(bad))
    table1 = Parameters()
    names = labels(files)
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
                    **{n: getattr(table1, n) for n in fit}).with_assignments(fixes)
            except ParameterError as err:
                raise UsageError(str(err)) from err
            lower = [n for n in ("tension_3", "tension_4") if n in rec.channel_names]
            if lower:
                tension = np.mean([rec.signal(n)[rec.release_index:] for n in lower], axis=0)
                checks[name] = tension_check(decay.t, decay.z1 - decay.z_eq, tension,
                                             settings.l_o)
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
    if drop_hidden:  # the default --fit: leave out, and name, what no recording can show
        hidden = unidentifiable(records, fit)
        for name, why in hidden.items():
            print(f"note: not fitting {name} ({why})", file=sys.stderr)
        fit = tuple(n for n in fit if n not in hidden)
    refuse_unidentifiable(records, fit)
    return records, checks, truths, fit


def refuse_unidentifiable(records: list[DecayRecord], fit: tuple[str, ...],
                          which: str = "these recordings") -> None:
    """UsageError naming every fitted parameter no record can show, and why."""
    hidden = unidentifiable(records, fit)
    if hidden:
        raise UsageError("; ".join(f"--fit {n}: not identifiable from {which} ({why})"
                                   for n, why in hidden.items()))


def between_runs(fits: list[tuple[DecayRecord, Identification]],
                 fit: tuple[str, ...]) -> dict[str, dict[str, float]]:
    """Each parameter's mean over separate fits of the runs, the sample SD between them and the
    standard error of that mean (SD / sqrt(n)): the uncertainty that includes the parameters'
    drift from run to run, which one joint fit cannot show."""
    out = {}
    for n in fit:
        values = np.array([one.values[n] for _, one in fits])
        sd = float(np.std(values, ddof=1))
        out[n] = {"mean": float(values.mean()), "sd": sd, "sem": sd / np.sqrt(values.size)}
    return out


def run(args: argparse.Namespace) -> int:
    fixed = {text.partition("=")[0].strip() for text in args.fix}
    if args.fit is None:
        fit = tuple(n for n in FITTABLE if n not in fixed)
        if not fit:
            raise UsageError("--fix: every fittable parameter is fixed; nothing to fit")
    else:
        fit = tuple(n.strip() for n in args.fit.split(",") if n.strip())
    bad = [n for n in fit if n not in FITTABLE]
    if bad or not fit:
        raise UsageError(f"--fit {args.fit}: fittable parameters are {', '.join(FITTABLE)}")
    if fixed & set(fit):
        raise UsageError(f"{sorted(fixed & set(fit))[0]} is both fitted and fixed")
    if args.plot is not None:
        check_new_file(args.plot, "--plot", PLOT_FORMATS)
    records, checks, truths, fit = load_records(args.paths, fit, args.fix,
                                                args.f_pt_from_load_cells,
                                                drop_hidden=args.fit is None)
    if args.per_run:
        for rec in records:
            refuse_unidentifiable([rec], fit, f"{rec.name} alone (--per-run)")
    result = identify(records, fit)
    per_run = [(rec, identify([rec], fit)) for rec in records] if args.per_run else []
    if args.plot is not None:
        rows = []
        for rec in records:
            p = rec.parameters.replace(**result.values)
            model = simulate(rec.model, p, z1_0=float(rec.z1[0]),
                             z2_0=None if rec.z2 is None else float(rec.z2[0]),
                             duration=rec.t[-1], rate=1 / (rec.t[1] - rec.t[0]))
            rows.append(RepetitionCurves(rec.name, rec.t, rec.z1, rec.z2, model.z1,
                                         0.05 * abs(float(rec.z1[0]))))
        plot_repetitions(args.plot, "measured and identified model", rows)
    summary = {
        "parameters": {n: {"value": result.values[n], "stderr": _number(result.stderr[n])}
                       for n in fit},
        "correlation": {"names": list(fit), "matrix": np.round(result.correlation, 4).tolist()},
        "rms_residual_m": result.rms_residual_m,
        "runs": [{"name": r.name, "model": r.model.value, "R_l": r.parameters.R_l,
                  "samples": int(r.t.size)} for r in records],
        "warnings": list(result.warnings),
        "converged": result.success,
        "message": result.message,
        "load_cells": {name: {"k_c": c.k_c, "f_pt": c.f_pt, "rms_residual_n": c.rms_residual_n}
                       for name, c in checks.items()},
        "plot": str(args.plot) if args.plot else None,
        "f_pt_by_run": {r.name: r.parameters.f_pt for r in records},
        "per_run": [{"name": rec.name, "converged": one.success,
                     "parameters": {n: {"value": one.values[n],
                                        "stderr": _number(one.stderr[n])}
                                    for n in fit},
                     "rms_residual_m": one.rms_residual_m[rec.name]}
                    for rec, one in per_run],
        "between_runs": between_runs(per_run, fit) if len(per_run) > 1 else None,
        "bench_truth": {name: t.as_json() for name, t in truths.items()} or None,
    }
    if args.json:
        print(json.dumps(summary, indent=2))
    else:
        print(f"joint fit of {len(records)} runs: "
              f"{'converged' if result.success else 'NOT converged'} ({result.message})")
        for n in fit:
            unit = Parameters.unit(n)
            error = result.stderr[n]
            spread = f"± {error:.2g}" if math.isfinite(error) else "(not identifiable)"
            print(f"  {n:5s} = {result.values[n]:.6g} {spread} {unit}")
        for name, rms in result.rms_residual_m.items():
            print(f"  RMS residual {name}: {rms * 1e3:.4f} mm")
        for rec, one in per_run:
            values = ", ".join(f"{n} = {one.values[n]:.6g} ± {one.stderr[n]:.2g}" for n in fit)
            print(f"  alone, {rec.name}: {values}")
        if len(per_run) > 1:
            for n, s in between_runs(per_run, fit).items():
                print(f"  between runs, {n}: mean {s['mean']:.6g}, SD {s['sd']:.2g}, standard "
                      f"error of the mean {s['sem']:.2g} (n = {len(per_run)})")
        for name, t in truths.items():
            print(f"  simulated bench truth {name}: mu = {t.mu:.6g}, f_pt = {t.f_pt:.6g} N")
        for name, c in checks.items():
            print(f"  load cells {name}: k_c = {c.k_c:.6g} N/m, f_pt = {c.f_pt:.4g} N "
                  "(tension against elongation)")
        for warning in result.warnings:
            print(f"  warning: {warning}")
    return EXIT_OK if result.success and all(one.success for _, one in per_run) else EXIT_FAILED


def _number(value: float) -> float | None:
    """JSON has no NaN: an undefined value is null."""
    return value if math.isfinite(value) else None
