"""``cdpr-bench sweep``: settling-time grids over one or two parameters (the paper's Figures 8,
10, 11 and 13), on local processes or a Dask cluster; interruptible and resumable."""

from __future__ import annotations

import argparse
import json
import sys
from concurrent.futures import BrokenExecutor
from pathlib import Path

from app.cli.executor_options import add_executor_options, executor_choice
from app.cli.option_types import seed_number
from app.cli.study_options import (
    DEFAULT_BAND,
    DEFAULT_DURATION_S,
    DEFAULT_RELEASE_M,
    add_study_options,
    add_uncertainty_options,
    base_parameters,
    check_study_options,
    uncertainty_from_args,
)
from app.cli.terminal import stop_on_signals
from app.errors import EXIT_ABORTED, EXIT_FAILED, EXIT_OK, UsageError
from app.executors import run_with_workers
from app.outputs import (
    PLOT_FORMATS,
    ClaimedFile,
    check_new_file,
    claim_existing_file,
    claim_new_file,
)

RESULT_FORMATS = ("h5", "hdf5", "nxs", "csv")
MAX_POINTS_PER_TASK = 10_000
RESULT_FLAGS = (("--z0", "z0", DEFAULT_RELEASE_M), ("--band", "band", DEFAULT_BAND),
                ("--duration", "duration", DEFAULT_DURATION_S))
"""The flags whose value a sweep file keeps in its spec: (flag, attribute, default)."""


def register(commands: argparse._SubParsersAction) -> None:
    p = commands.add_parser(
        "sweep",
        help="settling time over a 1-D or 2-D grid of parameters (heat map, HDF5/CSV)",
        description=(
            "Simulate a release at every point of a grid of one or two parameters (exact "
            "stick-slip, energy early stop) and record per point the settling time, whether it "
            "settled within --duration, the stick/slip switches and the share of the dissipated "
            "energy the damper took. Other parameters: Table 1, --parameters, --set. Ctrl-C "
            "writes what was computed to --out; --resume FILE completes it."
        ),
        epilog=("example: cdpr-bench sweep tmd --grid m_a=0.01:0.2:41 --grid k_a=2:40:41 "
                "--out fig11.h5 --plot fig11.png"),
    )
    p.add_argument("model", nargs="?", choices=["free", "tmd", "etmd"],
                   help="no damper, TMD or ETMD (not with --resume)")
    p.add_argument("--grid", action="append", default=[], metavar="NAME=START:STOP:N",
                   help="one grid axis (SI); once or twice")
    p.add_argument("--log", action="append", default=[], metavar="NAME",
                   help="space the axis NAME geometrically")
    add_study_options(p)
    p.add_argument("--out", type=Path, default=None, metavar="FILE.h5|FILE.csv",
                   help="write the results (HDF5 NeXus, or CSV); never overwritten")
    p.add_argument("--resume", type=Path, default=None, metavar="FILE",
                   help="complete the interrupted sweep in FILE (written back to FILE)")
    p.add_argument("--plot", type=Path, default=None, metavar="FILE.png",
                   help="heat map (2-D) or line (1-D) with the Table 1 point marked")
    p.add_argument("--points-per-task", type=int, default=None, metavar="N",
                   help="grid points per task (default: about one second of work)")
    add_uncertainty_options(p)
    p.add_argument("--statistic", choices=["median", "p90", "max"], default=None,
                   help="with --over / --protocol: map this statistic of each point's "
                        "settling-time distribution (default p90), plotted beside the nominal "
                        "map; --out stores every statistic; with --resume, the one printed")
    p.add_argument("--seed", type=seed_number, default=None, metavar="N",
                   help="with --draws: seed of the Latin-hypercube samples, from 0 to "
                        "2**32 - 1 (default 0; kept in --out and --json)")
    add_executor_options(p)
    p.add_argument("--json", action="store_true", help="print one JSON object")
    # None: not given, so that --resume can tell a flag given (compared with its file) from
    # a default (the file's value)
    p.set_defaults(run=run, z0=None, band=None, duration=None, samples=None)


def _take_defaults(args: argparse.Namespace) -> dict[str, float]:
    """The flags of RESULT_FLAGS and ``--samples`` given, with their values; those not given
    get their defaults in ``args``."""
    from app.cli.parameters_file import DEFAULT_SAMPLES

    given = {}
    for flag, name, default in (*RESULT_FLAGS, ("--samples", "samples", DEFAULT_SAMPLES)):
        if getattr(args, name) is None:
            setattr(args, name, default)
        else:
            given[flag] = getattr(args, name)
    return given


def _spec_from_args(args: argparse.Namespace):
    from analysis import Model
    from analysis.grid import GridAxis, GridError
    from analysis.sweep import SweepSpec
    from app.cli.parameters_file import load_identified
    from app.sweep_file import ParametersGiven

    if args.model is None:
        raise UsageError("give a model (free, tmd, etmd) or --resume FILE")
    if not args.grid:
        raise UsageError("give at least one --grid NAME=START:STOP:N")
    try:
        axes = [GridAxis.parse(text) for text in args.grid]
        names = [a.name for a in axes]
        unknown_log = sorted(set(args.log) - set(names))
        if unknown_log:
            raise UsageError(f"--log {unknown_log[0]}: not a grid axis ({', '.join(names)})")
        axes = [GridAxis(a.name, a.start, a.stop, a.n, a.name in args.log) for a in axes]
        base, identified = base_parameters(args, names)
        spec = SweepSpec(Model(args.model), base, tuple(axes), z1_0=args.z0, band=args.band,
                         duration=args.duration)
    except GridError as err:
        raise UsageError(str(err)) from err
    if identified is None:
        return spec, None
    return spec, ParametersGiven(str(args.parameters), load_identified(args),
                                 identified.names, args.samples)


def _statistic_asked(args: argparse.Namespace) -> bool:
    """A sweep under uncertainty asked for (``--over``, ``--protocol``, ...)."""
    return bool(args.over or args.protocol is not None or args.draws is not None or args.limit
                or args.statistic is not None)


def _resume(args: argparse.Namespace, flags: dict[str, float]):
    from analysis.distribution_sweep import DistributionSweep
    from app.sweep_file import format_of, read_sweep

    path: Path = args.resume
    if args.model is not None or args.grid or args.log or args.assignments:
        raise UsageError("--resume takes the model, grid and parameters from its file: "
                         "give none of them")
    if args.over or args.protocol is not None or args.draws is not None or args.limit:
        raise UsageError("--resume takes the uncertainty from its file: no --over, --draws, "
                         "--protocol, --limit")
    if args.out is not None:
        raise UsageError("--resume writes back to its own file: no --out")
    if not path.is_file() or format_of(path) is None:
        raise UsageError(f"--resume {path}: no such sweep file (.h5, .hdf5, .nxs, .csv)")
    claim = claim_existing_file(path, "--resume")  # the file as read below, written back
    if path.stat().st_size == 0:
        raise UsageError(f"--resume {path}: empty: the placeholder of a sweep that was killed "
                         "before it wrote its result, nothing to resume; delete it and run the "
                         "sweep again")
    try:
        result, given = read_sweep(path)
    except (OSError, KeyError, ValueError) as err:
        raise UsageError(f"--resume {path}: not a readable sweep file ({err})") from err
    _check_resumed_flags(path, result.spec, flags)
    if isinstance(result, DistributionSweep):
        if args.seed is not None and args.seed != result.uncertainty.seed:
            raise UsageError(f"--seed {args.seed}: this sweep was computed with --seed "
                             f"{result.uncertainty.seed} (kept in {path}): give the same or "
                             "leave it out")
    elif args.statistic is not None or args.seed is not None:
        raise UsageError(f"--resume {path}: a sweep without uncertainty: no --statistic, "
                         "--seed")
    _check_resumed_parameters(args, given, flags)
    return result, given, claim


def _check_resumed_flags(path: Path, spec, flags: dict[str, float]) -> None:
    """Each flag of RESULT_FLAGS given with ``--resume`` must be the value its file keeps."""
    kept = {"--z0": spec.z1_0, "--band": spec.band, "--duration": spec.duration}
    for flag, value in flags.items():
        if flag in kept and value != kept[flag]:
            raise UsageError(f"{flag} {value:g}: this sweep was computed with {flag} "
                             f"{kept[flag]:g} (kept in {path}): give the same or leave it out")


def _check_resumed_parameters(args: argparse.Namespace, given, flags: dict[str, float]) -> None:
    """``--parameters`` and ``--samples`` with ``--resume``: the file keeps what its sweep was
    given; the same may be given again, anything else is refused."""
    from app.cli.parameters_file import load_identified

    path, kept = args.resume, None if given is None else given.estimate
    if args.parameters is not None:
        if kept is None:
            raise UsageError(f"--resume {path}: this sweep keeps no --parameters estimate in "
                             f"its file: resume it without --parameters")
        if not given.same_estimate(load_identified(args)):
            raise UsageError(f"--parameters {args.parameters}: not the estimate this sweep was "
                             f"computed with (from {given.file}, kept in {path}): resume it "
                             "without --parameters")
    if "--samples" in flags and (kept is None or args.samples != given.samples):
        drawn = "it has no interval" if kept is None else f"it keeps --samples {given.samples}"
        raise UsageError(f"--resume takes the interval's draws from its file: no --samples "
                         f"{args.samples} ({drawn})")


def _new_statistic(args: argparse.Namespace):
    """A new sweep under uncertainty (``--over``, ``--protocol``): every point pending."""
    from analysis.distribution_sweep import DistributionSweep
    from analysis.grid import GridError
    from analysis.simulation_defaults import DEFAULT_RATE_HZ

    for flag, given in (("--limit", args.limit or None), ("--parameters", args.parameters)):
        if given is not None:
            raise UsageError(f"{flag}: not with a distribution sweep (--over, --protocol)")
    spec, _ = _spec_from_args(args)
    uncertainty = uncertainty_from_args(args, spec.model, spec.base, None,
                                        [a.name for a in spec.axes], rate=DEFAULT_RATE_HZ,
                                        seed=0 if args.seed is None else args.seed)
    if uncertainty is None:
        raise UsageError("--statistic: give the uncertain quantities with --over (or "
                         "--protocol)")
    try:
        return DistributionSweep.empty(spec, uncertainty)
    except GridError as err:
        raise UsageError(str(err)) from err


def _point_label(spec, p) -> str:
    units = {a.name: "" if p.unit(a.name) == "1" else " " + p.unit(a.name) for a in spec.axes}
    return ", ".join(f"{a.name} = {getattr(p, a.name):.4g}{units[a.name]}" for a in spec.axes)


def run(args: argparse.Namespace) -> int:
    flags = _take_defaults(args)
    where = executor_choice(args)
    if args.points_per_task is not None and not 1 <= args.points_per_task <= MAX_POINTS_PER_TASK:
        raise UsageError(f"--points-per-task {args.points_per_task}: must be from 1 to "
                         f"{MAX_POINTS_PER_TASK}")
    if args.plot is not None:
        check_new_file(args.plot, "--plot", PLOT_FORMATS)
    if args.resume is None and not _statistic_asked(args) and args.seed is not None:
        raise UsageError("--seed: seeds the samples of a distribution; give --over (or "
                         "--protocol) with it")
    claims: list[ClaimedFile] = []
    try:
        return _run(args, where, claims, flags)
    finally:
        for claim in claims:  # the placeholders of files never written
            claim.release()


def _run(args: argparse.Namespace, where, claims: list[ClaimedFile],
         flags: dict[str, float]) -> int:
    from analysis.distribution_sweep import DistributionSweep
    from analysis.sweep import SweepResult
    from analysis.sweep_summary import summarise_sweep
    from app.sweep_file import write_sweep

    if args.resume is not None:
        partial, given, claim = _resume(args, flags)
        claims.append(claim)
    else:
        check_study_options(args)
        if args.out is not None:
            check_new_file(args.out, "--out", RESULT_FORMATS)
        if _statistic_asked(args):
            partial, given = _new_statistic(args), None
        else:
            spec, given = _spec_from_args(args)
            partial = SweepResult.empty(spec)
        if args.out is not None:
            claims.append(claim_new_file(args.out, "--out", RESULT_FORMATS))
    spec = partial.spec
    under_uncertainty = isinstance(partial, DistributionSweep)
    statistic = args.statistic or "p90"
    out = claims[0] if claims else None
    plot = None
    if args.plot is not None:
        plot = claim_new_file(args.plot, "--plot", PLOT_FORMATS)
        claims.append(plot)

    to_compute = partial.pending.size
    before_s = (partial.nominal if under_uncertainty else partial).elapsed_s  # a resume's file
    with stop_on_signals(lambda: None, then_ignore=True) as signals:  # nothing below is cut
        whole, lost = _compute(args, where, partial, signals)
        done = spec.size - whole.pending.size
        if out is not None:
            try:
                write_sweep(out, whole, given)
            except OSError as err:
                kept = (f"; {out.path} keeps what it held before" if not out.new else "")
                _say(f"cannot write {out.path}: {err.strerror or err}; the {done} of "
                     f"{spec.size} points computed are lost{kept}")
                return EXIT_FAILED
        saved = (f"written to {out.path}; complete it with: cdpr-bench sweep --resume "
                 f"{out.path}" if out is not None else "not written (no --out)")
        if lost is not None:
            why = (str(lost) if not isinstance(lost, BrokenExecutor) else "a worker process "
                   "died again in a fresh pool (killed, or out of memory?)")
            _say(f"{why}: {done} of {spec.size} points computed, {saved}")
            return EXIT_FAILED
        if signals and not whole.complete:
            _say(f"interrupted after {done} of {spec.size} points, {saved}")
            return EXIT_ABORTED
        result = (whole.map(statistic) if under_uncertainty else whole).with_elapsed(
            (whole.nominal if under_uncertainty else whole).elapsed_s - before_s)  # this run
        if plot is not None:
            from app.design_plots import plot_sweep

            names = " x ".join(a.name for a in spec.axes)
            title = f"{spec.model.value.upper()}: settling time over {names}"
            try:
                if under_uncertainty:
                    u = whole.uncertainty
                    plot_sweep(plot, result, f"{title}, band {spec.band:.0%}",
                               nominal=whole.nominal, label=f"{statistic} over {u.size} "
                               f"samples of {', '.join(u.names)}")
                else:
                    plot_sweep(plot, result, f"{title} (band {spec.band:.0%}, z1(0) = "
                               f"{spec.z1_0 * 1e3:g} mm)")
            except OSError as err:
                results = ("in " + str(out.path) if out is not None
                           else "not written: no --out")
                _say(f"cannot write {plot.path}: {err.strerror or err} (the results are "
                     f"{results})")
                return EXIT_FAILED

    files = {"parameters_file": None if given is None else given.file,
             "out": None if out is None else str(out.path),
             "plot": None if plot is None else str(plot.path)}
    if under_uncertainty:
        _print_statistic(args, whole, result, summarise_sweep(result, computed=to_compute),
                         files, statistic)
        return EXIT_OK
    identified = None if given is None else given.identified
    summary = summarise_sweep(result, computed=to_compute, identified=identified,
                              samples=args.samples if identified is None else given.samples)
    check = None
    if summary.best is not None:
        from app.hold_tolerance import hold_tolerance_settling

        check = hold_tolerance_settling(spec.model, summary.best.parameters, {
            "z1_0": spec.z1_0, "band": spec.band, "duration": spec.duration, "rate": spec.rate})
    warning = "" if check is None else check.warning()
    if args.json:
        print(json.dumps(dict(_summary_data(result, summary, files), tolerance_check=None
                              if check is None else {"distribution": check.distribution.as_dict(),
                                                     "warning": warning or None}), indent=2))
    else:
        _print_summary(result, summary, files)
        if warning:
            print(f"warning: the best point: {warning}; sweep with --over z0=LOW:HIGH:N (or "
                  "--protocol) for a robust design")
    return EXIT_OK


def _statistic_warning(whole, best, statistic: str) -> str:
    """A sentence when the best point of a sweep under uncertainty is fragile: its p90 more
    than FRAGILE_RATIO times its nominal settling time (or, where that is not known, its
    ``statistic`` that many times its shortest sample), else empty."""
    import math

    from analysis.settling_distribution import FRAGILE_RATIO

    if best is None:
        return ""
    nominal = float(whole.nominal.settling_time_s.ravel()[best.index])
    if math.isfinite(nominal):
        p90 = float(whole.statistics["p90"].ravel()[best.index])
        if p90 > FRAGILE_RATIO * nominal:
            return (f"its p90 ({p90:.3g} s) is more than {FRAGILE_RATIO:g} times its nominal "
                    f"settling time ({nominal:.3g} s): the nominal value hides a long tail")
        return ""
    shortest = float(whole.statistics["min"].ravel()[best.index])
    value = best.settling_time_s
    if value > FRAGILE_RATIO * shortest:
        return (f"its {statistic} ({value:.3g} s) is {value / shortest:.0f} times its shortest "
                f"sample ({shortest:.3g} s; the nominal release did not settle)")
    return ""


def _print_statistic(args: argparse.Namespace, whole, result, summary, files,
                     statistic: str) -> None:
    """The map of ``statistic`` of a sweep under uncertainty (``whole``), printed or JSON."""
    import numpy as np

    u = whole.uncertainty
    warning = _statistic_warning(whole, summary.best, statistic)
    if args.json:
        data = dict(_summary_data(result, summary, files), best_warning=warning or None)
        nominal = whole.nominal.settling_time_s
        print(json.dumps(dict(data, statistic=statistic, samples=u.size,
                              uncertain=list(u.names), seed=u.seed,
                              nominal_settling_time_s=np.where(np.isfinite(nominal), nominal,
                                                               None).tolist()), indent=2))
    else:
        print(f"{statistic} of the settling time over {u.size} samples of "
              f"{', '.join(u.names)} at every point:")
        _print_summary(result, summary, files)
        if warning:
            print(f"warning: the best point: {warning}")


def _compute(args: argparse.Namespace, where, partial, signals: list[str]):
    """The sweep's pending points (a plain sweep, or one under uncertainty) on the executor
    of ``where``, until done or a stop signal; a worker process that dies costs a retry in a
    fresh pool (its chunk's points computed again). Returns the result (``partial``, filled
    in) and what ended it early: the BrokenExecutor of a second death, or a Dask cluster
    without workers (NoWorkersError)."""
    from analysis.distribution_sweep import DistributionSweep, sweep_distributions
    from analysis.sweep import run_sweep
    from app.cli.terminal import CountProgress, warn
    from app.dask_cluster import NoWorkersError

    bar = CountProgress("points", force=args.progress)

    def work(workers):
        if isinstance(partial, DistributionSweep):
            return sweep_distributions(partial, workers.executor, workers=workers.count,
                                       points_per_task=args.points_per_task, progress=bar,
                                       stops=lambda: len(signals))
        return run_sweep(partial.spec, workers.executor, result=partial, workers=workers.count,
                         points_per_task=args.points_per_task, progress=bar,
                         stops=lambda: len(signals))

    def lost(_error) -> None:
        bar.finish()
        warn("a worker process died (killed, or out of memory?); the points it was computing "
             "are computed again in a fresh pool")

    try:
        return run_with_workers(where, work, lost=lost), None
    except (BrokenExecutor, NoWorkersError) as error:
        return partial, error
    finally:
        bar.finish()


def _say(text: str) -> None:
    print(f"cdpr-bench sweep: {text}", file=sys.stderr)


def _summary_data(result, summary, files: dict[str, str | None]) -> dict:
    import numpy as np

    from analysis.sweep import PointStatus
    from app.sweep_file import STATUS_TEXT

    spec, best, uncertainty = result.spec, summary.best, summary.uncertainty

    def plain(a):
        return np.where(np.isfinite(a), a, None).tolist() if a.dtype.kind == "f" else a.tolist()

    return {
        "model": spec.model.value,
        "axes": [{"name": a.name, "unit": spec.base.unit(a.name), "log": a.log,
                  "values": a.values.tolist()} for a in spec.axes],
        "shape": list(spec.shape),
        "settling_time_s": plain(result.settling_time_s),
        "status": np.vectorize(lambda s: STATUS_TEXT[PointStatus(s)])(result.status).tolist(),
        "stick_slip_switches": result.switches.tolist(),
        "damper_dissipation_share": plain(result.damper_share),
        "counts": {STATUS_TEXT[s]: n for s, n in summary.counts.items()},
        "best": None if best is None else {
            "parameters": {a.name: getattr(best.parameters, a.name) for a in spec.axes},
            "settling_time_s": best.settling_time_s,
        },
        "uncertainty": None if uncertainty is None else {
            "method": "sampling", "samples": uncertainty.samples,
            "low_s": uncertainty.low_s, "high_s": uncertainty.high_s,
            "settled_fraction": uncertainty.settled_fraction},
        "band": spec.band, "z1_0_m": spec.z1_0, "duration_s": spec.duration,
        "parameters": spec.base.as_dict(), "parameters_file": files["parameters_file"],
        "elapsed_s": result.elapsed_s, "points_per_second": summary.points_per_second,
        "out": files["out"], "plot": files["plot"],
    }


def _print_summary(result, summary, files: dict[str, str | None]) -> None:
    from app.sweep_file import STATUS_TEXT

    spec, best, rate = result.spec, summary.best, summary.points_per_second
    shape = " x ".join(str(n) for n in spec.shape)
    print(f"{spec.model.value} sweep over {' x '.join(a.name for a in spec.axes)} "
          f"({shape} = {spec.size} points), band {spec.band:.0%}, z1(0) = {spec.z1_0 * 1e3:g} mm")
    counts = {STATUS_TEXT[s]: n for s, n in summary.counts.items()}
    print("  " + ", ".join(f"{k} {v}" for k, v in counts.items() if v or k == "settled"))
    if best is not None:
        print(f"  shortest settling time {best.settling_time_s:.2f} s at "
              f"{_point_label(spec, best.parameters)}")
    if summary.uncertainty is not None:
        print("  with the identification's uncertainty (sampling): "
              f"{summary.uncertainty.describe()}")
    if not summary.computed:
        print("  nothing left to compute: the file was complete")
    else:
        speed = "" if rate is None else f" ({rate:.1f} points/s)"
        print(f"  computed in {result.elapsed_s:.1f} s{speed}")
    if files["out"] is not None:
        print(f"  results  {files['out']}")
    if files["plot"] is not None:
        print(f"  plot     {files['plot']}")
