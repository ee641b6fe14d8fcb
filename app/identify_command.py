"""``cdpr-bench identify``: one joint fit of k_c, b_c, mu, b_a, C_em across recordings."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from analysis import ParameterError, Parameters, simulate
from analysis.identification import FITTABLE, DecayRecord, identify, tension_check
from app.analyze_command import collect
from app.decay import recorded_decay
from app.errors import EXIT_FAILED, EXIT_OK, UsageError
from app.outputs import PLOT_FORMATS, check_new_file, output_path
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
    p.add_argument("--fit", default=",".join(FITTABLE), metavar="NAMES",
                   help=f"comma-separated parameters to fit (default {','.join(FITTABLE)})")
    p.add_argument("--fix", action="append", default=[], metavar="NAME=VALUE",
                   help="set a parameter for every run (SI) instead of its metadata value")
    p.add_argument("--plot", type=output_path, default=None, metavar="FILE.png",
                   help="draw each run beside the fitted model into a new file (.png, .pdf, "
                        ".svg, ...; never overwritten)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(run=run)


def load_records(paths: list[Path], fit: tuple[str, ...], fixes: list[str]):
    """Decay records for identification: known settings from each file, fitted ones from
    Table 1, ``--fix`` values for all."""
    table1 = Parameters()
    records, checks = [], {}
    for path in collect(paths):
        verdict = validate_recording(path)
        if not verdict.ok:
            raise UsageError(f"{path}: {verdict.verdict}")
        with open_recording(path) as rec:
            decay = recorded_decay(rec)
            if decay is None or rec.model is None:
                raise UsageError(f"{path}: no release or no model in the recording")
            try:
                settings = rec.parameters.replace(
                    **{n: getattr(table1, n) for n in fit}).with_assignments(fixes)
            except ParameterError as err:
                raise UsageError(str(err)) from err
            records.append(DecayRecord(rec.model, settings, decay.t, decay.z1, decay.z2,
                                       path.stem))
            lower = [n for n in ("tension_3", "tension_4") if n in rec.channel_names]
            if lower:
                tension = np.mean([rec.signal(n)[rec.release_index:] for n in lower], axis=0)
                checks[path.stem] = tension_check(decay.t, decay.z1 - decay.z_eq, tension,
                                                  settings.l_o)
    if not records:
        raise UsageError("no recordings found")
    return records, checks


def run(args: argparse.Namespace) -> int:
    fit = tuple(n.strip() for n in args.fit.split(",") if n.strip())
    bad = [n for n in fit if n not in FITTABLE]
    if bad or not fit:
        raise UsageError(f"--fit {args.fit}: fittable parameters are {', '.join(FITTABLE)}")
    fixed = {text.partition("=")[0].strip() for text in args.fix}
    if fixed & set(fit):
        raise UsageError(f"{sorted(fixed & set(fit))[0]} is both fitted and fixed")
    if args.plot is not None:
        check_new_file(args.plot, "--plot", PLOT_FORMATS)
    records, checks = load_records(args.paths, fit, args.fix)
    result = identify(records, fit)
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
        "parameters": {n: {"value": result.values[n], "stderr": result.stderr[n]} for n in fit},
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
    }
    if args.json:
        print(json.dumps(summary, indent=2))
    else:
        print(f"joint fit of {len(records)} runs: "
              f"{'converged' if result.success else 'NOT converged'} ({result.message})")
        for n in fit:
            unit = Parameters.unit(n)
            print(f"  {n:5s} = {result.values[n]:.6g} ± {result.stderr[n]:.2g} {unit}")
        for name, rms in result.rms_residual_m.items():
            print(f"  RMS residual {name}: {rms * 1e3:.4f} mm")
        for name, c in checks.items():
            print(f"  load cells {name}: k_c = {c.k_c:.6g} N/m, f_pt = {c.f_pt:.4g} N "
                  "(tension against elongation)")
        for warning in result.warnings:
            print(f"  warning: {warning}")
    return EXIT_OK if result.success else EXIT_FAILED
