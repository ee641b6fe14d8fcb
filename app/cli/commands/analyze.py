"""``cdpr-bench analyze``: batch re-analysis of recordings into one table (and plots)."""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import TYPE_CHECKING

from app.cli.executor_options import add_executor_options, executor_choice
from app.cli.option_types import output_path
from app.errors import EXIT_ABORTED, EXIT_FAILED, EXIT_OK, UsageError
from app.outputs import check_new_file, claim_folder, create
from app.recording_files import collect_recordings

if TYPE_CHECKING:
    import pandas as pd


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
    add_executor_options(p)
    p.add_argument("--progress", action="store_true",
                   help="show the progress line even when stderr is not a terminal")
    p.add_argument("--json", action="store_true", help="print the rows as JSON")
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    if not 0.0 < args.band < 1.0:
        raise UsageError(f"--band {args.band}: must be a fraction in (0, 1)")
    where = executor_choice(args)
    if args.csv is not None:
        check_new_file(args.csv, "--csv", ("csv",))
    files = collect_recordings(args.paths)
    if not files:
        raise UsageError("no recordings (.h5, .hdf5, .nxs) found in the paths given")
    from app.batch_analysis import analyse_recordings
    from app.cli.terminal import stop_on_signals

    show = args.progress or sys.stderr.isatty()
    plots = None if args.plots is None else claim_folder(args.plots, "--plots")
    no_workers: list[Exception] = []
    with stop_on_signals(lambda: None, then_ignore=True) as signals:  # nothing below is cut
        try:
            rows = analyse_recordings(files, args.band, args.plots, where,
                                      _progress_bar if show else None,
                                      stops=lambda: len(signals), lost=no_workers.append)
        finally:
            if plots is not None:
                plots.release()
        if show:
            sys.stderr.write("\n")
        code = _report(args, rows, len(files)) if len(rows) else EXIT_OK
        if len(rows) < len(files):
            kept = ("; the table and --csv hold those" if args.csv is not None
                    else "; the table holds those")
            why = str(no_workers[0]) + ":" if no_workers else f"interrupted ({signals[0]})"
            print(f"cdpr-bench analyze: {why} after {len(rows)} of {len(files)} recordings"
                  f"{kept if len(rows) else ''}", file=sys.stderr)
            return EXIT_FAILED if no_workers else EXIT_ABORTED
    return code


def _report(args: argparse.Namespace, rows: pd.DataFrame, total: int) -> int:
    """Write ``--csv`` and print the rows (JSON or tables) of ``total`` files; the exit code
    of the rows."""
    from app.batch_analysis import settling_table

    if args.csv is not None:
        with create(args.csv, text=True) as f:
            rows.to_csv(f, index=False)
    if args.json:
        clean = rows.astype(object).where(rows.notna(), None)
        print(json.dumps(clean.to_dict(orient="records"), indent=2, default=_plain))
    else:
        print(_markdown(rows))
        table2 = settling_table(rows)
        if table2 is not None:
            print("\nsettling times (s), like the paper's Table 2:\n")
            print(_markdown(table2))
        failed = int((~rows["ok"]).sum())
        print(f"\n{len(rows) - failed} of {total} recordings analysed"
              + (f"; {failed} could not be (see 'reason')" if failed else ""))
    return EXIT_OK if bool(rows["ok"].all()) else EXIT_FAILED


def _progress_bar(done: int, total: int) -> None:
    bar = "#" * (30 * done // total)
    sys.stderr.write(f"\ranalysing [{bar:<30}] {done}/{total}")
    sys.stderr.flush()


def _markdown(df: pd.DataFrame) -> str:
    import pandas as pd

    def cell(value: object) -> str:
        if value is None or value is pd.NA or (isinstance(value, float) and math.isnan(value)):
            return ""
        return f"{value:.3f}" if isinstance(value, float) else str(value)

    lines = ["| " + " | ".join(df.columns) + " |", "|" + "---|" * len(df.columns)]
    lines += ["| " + " | ".join(cell(v) for v in row) + " |"
              for row in df.itertuples(index=False)]
    return "\n".join(lines)


def _plain(value: object) -> object:
    import numpy as np

    if isinstance(value, np.generic):
        return value.item()
    raise TypeError(type(value).__name__)
