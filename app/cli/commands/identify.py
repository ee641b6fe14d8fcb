"""``cdpr-bench identify``: one joint fit of k_c, b_c, mu, b_a, C_em across recordings."""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import TYPE_CHECKING

from analysis.identification_budget import MAX_EVALUATIONS, MAX_FIT_STEPS
from analysis.parameters import FITTABLE
from app.cli.option_types import output_path
from app.errors import EXIT_FAILED, EXIT_OK, UsageError
from app.outputs import PLOT_FORMATS, check_new_file

if TYPE_CHECKING:
    from app.identification_run import IdentificationRun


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
    p.add_argument("--max-evaluations", type=int, default=MAX_EVALUATIONS, metavar="N",
                   help=f"budget of each fit (the joint one, each run alone): N model "
                        f"evaluations, and N times the integration steps of one at the "
                        f"starting values, at most {MAX_FIT_STEPS:.0e} (default {MAX_EVALUATIONS}; "
                        "a fit of Table 1 takes 60 to 160); a fit that would exceed it stops "
                        "with one line, exit 1")
    p.add_argument("--plot", type=output_path, default=None, metavar="FILE.png",
                   help="draw each run beside the fitted model into a new file (.png, .pdf, "
                        ".svg, ...; never overwritten)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    named = [text.partition("=")[0].strip() for text in args.fix]
    fixed = set(named)
    again = sorted({n for n in named if named.count(n) > 1})
    if again:
        raise UsageError(f"--fix {again[0]} is given twice (give each parameter once)")
    if args.f_pt_from_load_cells and "f_pt" in fixed:
        raise UsageError("--fix f_pt and --f-pt-from-load-cells both set the pretension: "
                         "choose one")
    if args.fit is None:
        fit = tuple(n for n in FITTABLE if n not in fixed)
        if not fit:
            raise UsageError("--fix: every fittable parameter is fixed; nothing to fit")
    else:
        fit = tuple(n.strip() for n in args.fit.split(",") if n.strip())
    bad = [n for n in fit if n not in FITTABLE]
    if bad or not fit:
        raise UsageError(f"--fit {args.fit}: fittable parameters are {', '.join(FITTABLE)}")
    twice = sorted({n for n in fit if fit.count(n) > 1})
    if twice:
        raise UsageError(f"--fit {args.fit}: {twice[0]} is named twice (name each parameter "
                         "once)")
    if fixed & set(fit):
        raise UsageError(f"{sorted(fixed & set(fit))[0]} is both fitted and fixed")
    if args.max_evaluations < 1:
        raise UsageError(f"--max-evaluations {args.max_evaluations}: must be at least 1")
    if args.plot is not None:
        check_new_file(args.plot, "--plot", PLOT_FORMATS)
    from analysis.identification import FitFailedError
    from app.cli.terminal import termination_as_interrupt
    from app.identification_run import identify_recordings

    try:
        with termination_as_interrupt():
            found = identify_recordings(args.paths, fit, args.fix,
                                        f_pt_from_load_cells=args.f_pt_from_load_cells,
                                        per_run=args.per_run,
                                        drop_unidentifiable=args.fit is None, plot=args.plot,
                                        note=_note, max_evaluations=args.max_evaluations)
    except FitFailedError as err:
        print(f"cdpr-bench identify: {err}; nothing written", file=sys.stderr)
        return EXIT_FAILED
    runs = len(found.decays.records)
    if runs > 1 and not args.per_run:
        _note(f"the standard errors assume the {runs} runs share the fitted values; --per-run "
              "fits each alone and warns where they disagree beyond their errors")
    if args.json:
        print(json.dumps(_summary(found, args.plot), indent=2))
    else:
        _print(found)
    return EXIT_OK if found.converged else EXIT_FAILED


def _summary(found: IdentificationRun, plot: Path | None) -> dict[str, object]:
    fit, result, records = found.fit, found.joint, found.decays.records
    return {
        "parameters": {n: {"value": result.values[n], "stderr": _number(result.stderr[n])}
                       for n in fit},
        "correlation": {"names": list(fit), "matrix": result.correlation.round(4).tolist()},
        "rms_residual_m": result.rms_residual_m,
        "runs": [{"name": r.name, "model": r.model.value, "R_l": r.parameters.R_l,
                  "samples": int(r.t.size)} for r in records],
        "warnings": list(found.warnings),
        "converged": result.success,
        "message": result.message,
        "load_cells": {name: {"k_c": c.k_c, "f_pt": c.f_pt, "rms_residual_n": c.rms_residual_n}
                       for name, c in found.decays.load_cells.items()},
        "plot": str(plot) if plot else None,
        "f_pt_by_run": {r.name: r.parameters.f_pt for r in records},
        "per_run": [{"name": rec.name, "converged": one.success,
                     "parameters": {n: {"value": one.values[n],
                                        "stderr": _number(one.stderr[n])}
                                    for n in one.names},
                     "rms_residual_m": one.rms_residual_m[rec.name]}
                    for rec, one in found.per_run],
        "between_runs": {n: {k: _number(v) if isinstance(v, float) else v
                             for k, v in stats.items()}
                         for n, stats in (found.between_runs or {}).items()}
        if found.between_runs is not None else None,
        "bench_truth": {name: t.as_json() for name, t in found.decays.bench_truth.items()}
        or None,
    }


def _print(found: IdentificationRun) -> None:
    from analysis import Parameters

    fit, result, per_run = found.fit, found.joint, found.per_run
    print(f"joint fit of {len(found.decays.records)} runs: "
          f"{'converged' if result.success else 'NOT converged'} ({result.message})")
    for n in fit:
        error = result.stderr[n]
        spread = f"± {error:.2g}" if math.isfinite(error) else "(not identifiable)"
        print(f"  {n:5s} = {result.values[n]:.6g} {spread} {Parameters.unit(n)}")
    for name, rms in result.rms_residual_m.items():
        print(f"  RMS residual {name}: {rms * 1e3:.4f} mm")
    for rec, one in per_run:
        values = ", ".join(f"{n} = {one.values[n]:.6g} ± {one.stderr[n]:.2g}"
                           for n in one.names)
        print(f"  alone, {rec.name}: {values}")
    for n, s in (found.between_runs or {}).items():
        print(f"  between runs, {n}: mean {s['mean']:.6g}, SD {s['sd']:.2g}, standard "
              f"error of the mean {s['sem']:.2g} (n = {s['n']})")
    for name, t in found.decays.bench_truth.items():
        print(f"  simulated bench truth {name}: mu = {t.mu:.6g}, f_pt = {t.f_pt:.6g} N")
    for name, c in found.decays.load_cells.items():
        print(f"  load cells {name}: k_c = {c.k_c:.6g} N/m, f_pt = {c.f_pt:.4g} N "
              "(tension against elongation)")
    for warning in found.warnings:
        print(f"  warning: {warning}")


def _note(text: str) -> None:
    print(f"note: {text}", file=sys.stderr)


def _number(value: float) -> float | None:
    """JSON has no NaN: an undefined value is null."""
    return value if math.isfinite(value) else None
