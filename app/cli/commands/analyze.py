"""``cdpr-bench analyze``: batch re-analysis of recordings into one table (and plots)."""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
from collections import Counter
from dataclasses import replace
from pathlib import Path

import numpy as np
import pandas as pd

from analysis import backbone, envelope
from app.cli.executor_options import add_executor_options, executor_choice
from app.cli.option_types import output_path
from app.decay import compare_with_model, measured_settling, recorded_decay
from app.errors import EXIT_FAILED, EXIT_OK, UsageError
from app.executors import ExecutorChoice, open_executor
from app.outputs import RECORDING_FORMATS, check_new_file, claim_folder, create
from app.plots import plot_decay_character
from daq.reader import open_recording, validate_recording

SUFFIXES = {"." + f for f in RECORDING_FORMATS}
COLUMNS = ["file", "ok", "model", "release_mm", "settling_time_s", "simulated_settling_time_s",
           "difference_s", "rms_residual_mm", "f_start_hz", "f_end_hz", "samples", "reason"]


def register(commands: argparse._SubParsersAction) -> None:
    p = commands.add_parser(
        "analyze",
        help="re-analyse recordings: settling, envelope, backbone, comparison with the model",
        description=(
            "Analyse every recording given (folders: every .h5/.hdf5/.nxs file inside, "
            "recursively): settling time about the equilibrium of the settled tail, amplitude "
            "envelope, frequency-against-amplitude backbone, and the simulation of the run's own "
            "parameters from its measured release (simulated settling time, RMS residual). One "
            "row per file; a file that is not a complete recording gets a row saying why. Exit "
            "code 1 when any file could not be analysed."
        ),
    )
    p.add_argument("paths", nargs="+", type=Path, metavar="PATH")
    p.add_argument("--band", type=float, default=0.05, metavar="FRAC",
                   help="settling band, fraction of the release displacement (default 0.05)")
    p.add_argument("--csv", type=output_path, default=None, metavar="FILE.csv",
                   help="write the table into a new CSV file (never overwritten)")
    p.add_argument("--plots", type=output_path, default=None, metavar="DIR",
                   help="write one envelope/backbone figure per run into DIR (new or empty)")
    add_executor_options(p, "--jobs")
    p.add_argument("--json", action="store_true", help="print the rows as JSON")
    p.set_defaults(run=run)


def collect(paths: list[Path]) -> list[Path]:
    """The recordings named or inside the folders named, each once, in the order given."""
    files: list[Path] = []
    for path in paths:
        if path.is_dir() and path.suffix not in SUFFIXES:
            files += sorted(f for f in path.rglob("*") if f.suffix in SUFFIXES)  # folders too:
            # a folder named like a recording gets its row saying so
        elif path.exists() or path.is_symlink():
            files.append(path)
        else:
            raise UsageError(f"{path}: no such file or folder")
    seen: set[Path] = set()
    return [f for f in files if not (f.resolve() in seen or seen.add(f.resolve()))]


def labels(files: list[Path]) -> dict[Path, str]:
    """A unique name per file for plots and results: its stem, or where stems repeat its path
    below the folder common to all (``a/run.h5``, ``b/run.h5`` -> ``a__run``, ``b__run``)."""
    stems = Counter(f.stem for f in files)
    root = Path(os.path.commonpath([f.resolve().parent for f in files])) if files else Path()
    out = {}
    for f in files:
        if stems[f.stem] == 1:
            out[f] = f.stem
        else:
            out[f] = "__".join(f.resolve().relative_to(root).with_suffix("").parts)
    return out


def analyse_file(path: Path, band: float, plot_dir: Path | None,
                 label: str = "") -> dict[str, object]:
    """One row of the table; never raises for a bad file (the row says why). The plot is
    ``plot_dir/label.png`` (label: the file's stem by default)."""
    row: dict[str, object] = dict.fromkeys(COLUMNS)
    row.update(file=str(path), ok=False)
    verdict = validate_recording(path)
    if not verdict.ok:
        row["reason"] = verdict.verdict
        return row
    try:
        with open_recording(path) as rec:
            decay = recorded_decay(rec)
            model, parameters, samples = rec.model, rec.parameters, rec.n_samples
        row["samples"] = samples
        if decay is None:
            row["reason"] = "no release in the recording"
            return row
        z = decay.z1 - decay.z_eq
        measured = measured_settling(decay, band)
        comparison = compare_with_model(decay, model, parameters, band)
        bone = backbone(decay.t, z, min_amplitude=5 * 2e-6)
        row.update(
            model=model.value,
            release_mm=comparison.release_displacement_m * 1e3,
            settling_time_s=measured.time_s if measured.settled else None,
            simulated_settling_time_s=(comparison.simulated.time_s
                                       if comparison.simulated.settled else None),
            rms_residual_mm=comparison.rms_residual_m * 1e3,
            f_start_hz=float(bone.frequency[0]) if bone.frequency.size else None,
            f_end_hz=float(bone.frequency[-1]) if bone.frequency.size else None,
        )
        if row["settling_time_s"] is not None and row["simulated_settling_time_s"] is not None:
            row["difference_s"] = row["settling_time_s"] - row["simulated_settling_time_s"]
        row["ok"] = True
        row["reason"] = "" if measured.settled else "did not settle within the record"
        if plot_dir is not None:
            n = comparison.simulated_z1.size
            plot_decay_character(
                plot_dir / f"{label or path.stem}.png", f"{path.name} ({model.value})",
                envelope(decay.t, z), envelope(decay.t[:n], comparison.simulated_z1),
                bone, backbone(decay.t[:n], comparison.simulated_z1, min_amplitude=1e-5),
            )
    except Exception as err:  # a damaged file must not stop the batch
        row["ok"] = False
        row["reason"] = f"cannot analyse: {type(err).__name__}: {err}".splitlines()[0]
    return row


def _markdown(df: pd.DataFrame) -> str:
    def cell(value: object) -> str:
        if value is None or value is pd.NA or (isinstance(value, float) and math.isnan(value)):
            return ""
        return f"{value:.3f}" if isinstance(value, float) else str(value)

    lines = ["| " + " | ".join(df.columns) + " |", "|" + "---|" * len(df.columns)]
    lines += ["| " + " | ".join(cell(v) for v in row) + " |"
              for row in df.itertuples(index=False)]
    return "\n".join(lines)


def settling_table(df: pd.DataFrame) -> pd.DataFrame | None:
    """Models as columns, a Simulated row and one row per test (the paper's Table 2)."""
    good = df[df["ok"]]
    if good["model"].nunique() < 2:
        return None
    columns = {}
    for model, group in good.groupby("model", sort=False):
        values = [group["simulated_settling_time_s"].mean(), *group["settling_time_s"]]
        columns[model] = pd.Series(values)
    table = pd.DataFrame(columns)
    table.insert(0, "", ["Simulated"] + [f"Test {k}" for k in range(1, len(table))])
    return table


def run(args: argparse.Namespace) -> int:
    if not 0.0 < args.band < 1.0:
        raise UsageError(f"--band {args.band}: must be a fraction in (0, 1)")
    where = executor_choice(args)
    if args.csv is not None:
        check_new_file(args.csv, "--csv", ("csv",))
    files = collect(args.paths)
    if not files:
        raise UsageError("no recordings (.h5, .hdf5, .nxs) found in the paths given")
    if args.plots is None:
        return _analyse(args, files, where)
    plots = claim_folder(args.plots, "--plots")
    try:
        return _analyse(args, files, where)
    finally:
        plots.release()


def _analyse(args: argparse.Namespace, files: list[Path], where: ExecutorChoice) -> int:
    show = sys.stderr.isatty()
    rows = []
    names = labels(files)
    with open_executor(replace(where, workers=min(where.workers, len(files)))) as workers:
        futures = [workers.executor.submit(analyse_file, f, args.band, args.plots, names[f])
                   for f in files]
        for done, future in enumerate(futures, start=1):
            rows.append(future.result())
            if show:
                bar = "#" * (30 * done // len(files))
                sys.stderr.write(f"\ranalysing [{bar:<30}] {done}/{len(files)}")
                sys.stderr.flush()
    if show:
        sys.stderr.write("\n")
    df = pd.DataFrame(rows, columns=COLUMNS)
    df["samples"] = df["samples"].astype("Int64")
    if args.csv is not None:
        with create(args.csv, text=True) as f:
            df.to_csv(f, index=False)
    if args.json:
        clean = df.astype(object).where(df.notna(), None)
        print(json.dumps(clean.to_dict(orient="records"), indent=2, default=_plain))
    else:
        print(_markdown(df))
        table2 = settling_table(df)
        if table2 is not None:
            print("\nsettling times (s), like the paper's Table 2:\n")
            print(_markdown(table2))
        failed = int((~df["ok"]).sum())
        print(f"\n{len(df) - failed} of {len(df)} recordings analysed"
              + (f"; {failed} could not be (see 'reason')" if failed else ""))
    return EXIT_OK if bool(df["ok"].all()) else EXIT_FAILED


def _plain(value: object) -> object:
    if isinstance(value, np.generic):
        return value.item()
    raise TypeError(type(value).__name__)
