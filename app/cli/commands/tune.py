"""``cdpr-bench tune``: the damper settings of shortest settling time, beside the classical
linear tunings, all simulated with the nonlinear model and dry friction."""

from __future__ import annotations

import argparse
import json
import math
import sys

from app.cli.executor_options import add_executor_options, executor_choice
from app.cli.option_types import seed_number
from app.cli.study_options import (
    add_study_options,
    add_uncertainty_options,
    base_parameters,
    check_study_options,
    limits_from_args,
    uncertainty_from_args,
)
from app.errors import EXIT_FAILED, EXIT_OK, UsageError
from app.executors import run_with_workers

DEFAULT_EVALUATIONS = 400


def register(commands: argparse._SubParsersAction) -> None:
    p = commands.add_parser(
        "tune",
        help="minimise the settling time over damper parameters; compare classical tunings",
        description=(
            "Global minimisation of the simulated settling time over the --vary parameters "
            "(a coarse grid, then scipy's differential evolution seeded with its best points, "
            "then a local refinement of the best design on half of the remaining designs), "
            "beside Den Hartog's tuning and the free-decay optimum of the linearised system "
            "(for the ETMD through the load resistance R_l), each simulated with the nonlinear "
            "model, with its dry friction and without (mu = 0)."
        ),
        epilog="example: cdpr-bench tune tmd --vary m_a,k_a --bounds k_a=4:30 --json",
    )
    p.add_argument("model", choices=["tmd", "etmd"], help="TMD or ETMD")
    p.add_argument("--vary", required=True, metavar="NAME,NAME",
                   help="comma-separated parameters to optimise (one or two)")
    p.add_argument("--bounds", action="append", default=[], metavar="NAME=LO:HI",
                   help="search range of a varied parameter (SI); defaults: m_a 0.01:0.2, "
                        "k_a 2:40, b_a 0:1, mu 0:0.2, C_em 0:10, R_l 0:200")
    p.add_argument("--max-evaluations", type=int, default=DEFAULT_EVALUATIONS, metavar="N",
                   help=f"simulations in all, grid included (default {DEFAULT_EVALUATIONS}, at "
                        "most 20000)")
    p.add_argument("--grid-points", type=int, default=None, metavar="N",
                   help="coarse-grid points per varied parameter (default: about 50 in all)")
    p.add_argument("--seed", type=seed_number, default=1,
                   help="seed of the optimiser and of --draws, from 0 to 2**32 - 1 (default 1)")
    add_study_options(p)
    add_uncertainty_options(p)
    p.add_argument("--objective", choices=["nominal", "median", "p90", "max"], default=None,
                   help="what to minimise: the nominal release's settling time, or a statistic "
                        "of its distribution over --over / --protocol (default: p90 when an "
                        "uncertainty is given, else nominal)")
    add_executor_options(p)
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(run=run)


def _bounds(args: argparse.Namespace, names: list[str]) -> dict[str, tuple[float, float]]:
    from analysis.tuning import DEFAULT_BOUNDS

    given: dict[str, tuple[float, float]] = {}
    for text in args.bounds:
        name, sep, spec = text.partition("=")
        name = name.strip()
        low, colon, high = spec.partition(":")
        try:
            if not sep or not colon:
                raise ValueError
            given[name] = (float(low), float(high))
        except ValueError:
            raise UsageError(f"--bounds {text!r}: expected NAME=LO:HI") from None
        if name not in names:
            raise UsageError(f"--bounds {name}: not a --vary parameter ({', '.join(names)})")
    out = {}
    for name in names:
        if name in given:
            out[name] = given[name]
        elif name in DEFAULT_BOUNDS:
            out[name] = DEFAULT_BOUNDS[name]
        else:
            raise UsageError(f"--vary {name}: give its search range with --bounds {name}=LO:HI")
    return out


def run(args: argparse.Namespace) -> int:
    from analysis import Model
    from analysis.grid import MAX_AXES, GridError
    from analysis.tuning import TuningSpec, coarse_grid_points, tuning_study

    where = executor_choice(args)
    check_study_options(args)
    names = [n.strip() for n in args.vary.split(",") if n.strip()]
    if not 1 <= len(names) <= MAX_AXES or len(set(names)) != len(names):
        raise UsageError(f"--vary {args.vary}: one or two different parameter names (the "
                         "coarse grid is a sweep of one or two axes)")
    if not 1 <= args.max_evaluations <= 20_000:
        raise UsageError(f"--max-evaluations {args.max_evaluations}: must be from 1 to 20000")
    if args.grid_points is not None and not 2 <= args.grid_points <= 100:
        raise UsageError(f"--grid-points {args.grid_points}: must be from 2 to 100")
    model = Model(args.model)
    bounds = _bounds(args, names)
    base, identified = base_parameters(args, names)
    from analysis.simulation_defaults import DEFAULT_RATE_HZ

    uncertainty = uncertainty_from_args(args, model, base, identified, names,
                                        rate=DEFAULT_RATE_HZ, seed=args.seed)
    limits = limits_from_args(args)
    objective = args.objective or ("p90" if uncertainty is not None else "nominal")
    if objective != "nominal" and uncertainty is None:
        raise UsageError(f"--objective {objective}: a distribution needs an uncertainty "
                         "(--over NAME=LOW:HIGH:N, or --protocol FILE.toml)")
    grid_size = coarse_grid_points(len(names), args.grid_points) ** len(names)
    if grid_size > args.max_evaluations:
        raise UsageError(f"the coarse grid ({grid_size} points) exceeds --max-evaluations "
                         f"{args.max_evaluations}: raise --max-evaluations or lower "
                         "--grid-points")
    try:
        spec = TuningSpec(model, base, bounds, grid_points=args.grid_points,
                          max_evaluations=args.max_evaluations, seed=args.seed, z1_0=args.z0,
                          band=args.band, duration=args.duration, uncertainty=uncertainty,
                          objective=objective, limits=limits)
    except GridError as err:
        raise UsageError(str(err)) from err

    from concurrent.futures import BrokenExecutor

    from app.cli.terminal import CountProgress, termination_as_interrupt, warn
    from app.dask_cluster import NoWorkersError

    bar = CountProgress("evaluations", force=args.progress)
    reference = "Table 1" if args.parameters is None else "identified bench"

    def work(workers):
        return tuning_study(spec, workers.executor, workers=workers.count, progress=bar,
                            identified=identified, samples=args.samples, reference=reference)

    def lost(_error) -> None:
        bar.finish()
        warn("a worker process died (killed, or out of memory?); the study starts again in a "
             "fresh pool (the same seed: the same result)")

    try:
        with termination_as_interrupt():
            study = run_with_workers(where, work, lost=lost)
    except BrokenExecutor:
        print("cdpr-bench tune: a worker process died again in a fresh pool (killed, or out of "
              "memory?); nothing to keep (tune writes no file): run it again", file=sys.stderr)
        return EXIT_FAILED
    except NoWorkersError as error:
        print(f"cdpr-bench tune: {error}; nothing to keep (tune writes no file)",
              file=sys.stderr)
        return EXIT_FAILED
    finally:
        bar.finish()
    check = None if uncertainty is not None else _tolerance_check(study)
    if args.json:
        print(json.dumps(_summary(study, names, identified is not None, check), indent=2))
    else:
        _print_table(study, names)
        _print_robust(study, check)
    return EXIT_OK


def _tolerance_check(study):
    """The optimum released over the default hold tolerance (z0 +- 10 %, seven releases): what
    a nominal tuning without an uncertainty says about its recommendation's tail."""
    from app.hold_tolerance import hold_tolerance_settling

    return hold_tolerance_settling(study.spec.model, study.optimum.parameters,
                                   study.spec.options)


def _seconds(evaluation) -> float | None:
    from analysis.sweep import PointStatus

    return evaluation.settling_time_s if evaluation.status is PointStatus.SETTLED else None


def _finite(value: float) -> float | None:
    return value if math.isfinite(value) else None


def _entry(design, tuning=None, robust=None, objective: str = "nominal") -> dict:
    out = {"parameters": dict(design.design.changes), "settling_time_s": design.settling_time_s,
           "settling_time_without_dry_friction_s": design.settling_time_without_dry_friction_s}
    if design.uncertainty is not None:
        out["uncertainty_95_s"] = [design.uncertainty.low_s, design.uncertainty.high_s]
    if robust is not None:
        out.update(
            settling_time_s=_finite(robust.value(objective)), objective=objective,
            nominal_settling_time_s=_finite(robust.nominal_s),
            distribution=None if robust.distribution is None else robust.distribution.as_dict(),
            limits_broken=[b.describe() for b in robust.broken],
            binding_limits=[b.name for b in robust.broken],
            warning=robust.warning() or None)
    if tuning is not None:
        out.update(name=tuning.name, frequency_ratio=tuning.frequency_ratio,
                   damping_ratio=tuning.damping_ratio,
                   viscous_n_s_per_m=tuning.viscous_n_s_per_m,
                   feasible=tuning.feasible, note=tuning.note)
    return out


def _evaluation(e) -> dict:
    out = {"parameters": e.parameters, "settling_time_s": _seconds(e),
           "status": e.status.name.lower()}
    if e.given_up_above_s is not None:
        return dict(out, status="given_up", above_s=e.given_up_above_s)
    if e.robust is not None:
        dist = e.robust.distribution
        if e.robust.nominal is not None:  # a statistic's tuning does not release it
            out.update(nominal_settling_time_s=_finite(e.robust.nominal_s))
        out.update(limits_broken=[b.describe() for b in e.robust.broken])
        if dist is not None:
            out.update({s: _finite(dist.statistic(s)) for s in ("min", "median", "p90", "max")},
                       not_settled=dist.not_settled)
    return out


def _summary(study, names: list[str], sampled: bool, check) -> dict:
    spec, primary = study.spec, study.primary
    objective = spec.objective

    def entry(design, tuning=None):
        return _entry(design, tuning, study.robust_of(design), objective)

    uncertainty = spec.uncertainty
    nominal = study.nominal_optimum
    return {
        "model": spec.model.value, "vary": names,
        "bounds": {n: list(b) for n, b in spec.bounds.items()},
        "objective": objective, "objective_note": _objective_note(spec),
        "best": entry(study.optimum),
        "grid_best": entry(study.grid_best),
        "nominal_optimum": None if nominal is None else entry(nominal),
        "reference": dict(entry(study.reference), name=study.reference.design.label),
        "baselines": [entry(d, t) for d, t in zip(study.baseline_designs, study.baselines,
                                                  strict=True)],
        "evaluations": [_evaluation(e) for e in study.tuning.evaluations],
        "uncertain": None if uncertainty is None else {
            "names": list(uncertainty.names), "samples": uncertainty.size,
            "draws": uncertainty.draws,
            "ranges": [{"name": r.name, "low": r.low, "high": r.high, "n": r.n}
                       for r in uncertainty.ranges]},
        "limits": spec.limits.as_dict(),
        "tolerance_check": None if check is None else {
            "distribution": check.distribution.as_dict(), "warning": check.warning() or None},
        "linearised_primary": {"stiffness_n_per_m": primary.stiffness_n_per_m,
                               "frequency_rad_s": primary.frequency_rad_s,
                               "mass_ratio": study.mass_ratio},
        "uncertainty_method": "sampling" if sampled else None,
        "ranking_note": study.comparison.ranking_note, "message": study.tuning.message,
        "band": spec.band, "z1_0_m": spec.z1_0, "duration_s": spec.duration,
        "parameters": spec.base.as_dict(),
    }


def _objective_note(spec) -> str:
    if spec.objective == "nominal":
        return ("objective nominal: the settling time of the release at exactly z0 = "
                f"{spec.z1_0 * 1e3:g} mm; it ignores the release tolerance and every other "
                "uncertainty")
    return (f"objective {spec.objective}: over {spec.uncertainty.size} samples of "
            f"{', '.join(spec.uncertainty.names)} a design")


def _print_robust(study, check) -> None:
    """The designs' distributions, the limits they break, the objective and the warnings."""
    spec = study.spec
    print(_objective_note(spec))
    if study.robust:
        print(f"{'design':18s}{'nominal':>10s}{'median':>10s}{'p90':>10s}{'max':>10s}"
              f"{'never':>7s}  limits")
        for design, robust in zip(study.comparison.designs, study.robust, strict=True):
            dist = robust.distribution
            cells = [robust.nominal_s] + ([dist.statistic(s) for s in ("median", "p90", "max")]
                                          if dist is not None else [math.nan] * 3)
            never = f"{dist.not_settled:.0%}" if dist is not None else "-"
            broken = "; ".join(b.describe() for b in robust.broken) or "ok"
            print(f"{design.design.label:18s}" + "".join(f"{_cell(v):>10s}" for v in cells)
                  + f"{never:>7s}  {broken}")
        best = study.robust_of(study.optimum)
        if best.broken:
            print("no design found within the limits: the best found breaks "
                  + ", ".join(b.describe() for b in best.broken))
        if best.warning():
            print(f"warning: the {study.optimum.design.label}: {best.warning()}")
    if check is not None:
        dist = check.distribution
        print(f"the optimum over the hold tolerance z0 {dist.samples[0]['z0'] * 1e3:g} to "
              f"{dist.samples[-1]['z0'] * 1e3:g} mm: {dist.describe()}")
        if check.warning():
            print(f"warning: the optimum: {check.warning()}; tune with --over z0=LOW:HIGH:N "
                  "(or --protocol) for a robust design")


def _cell(seconds: float) -> str:
    if math.isnan(seconds):
        return "-"
    return "never" if math.isinf(seconds) else f"{seconds:.3g} s"


def _print_table(study, names: list[str]) -> None:
    spec, primary, base = study.spec, study.primary, study.spec.base
    print(f"{spec.model.value} tuning of {', '.join(names)}: {len(study.tuning.evaluations)} "
          f"simulations ({study.tuning.message}); band {spec.band:.0%}, "
          f"z1(0) = {spec.z1_0 * 1e3:g} mm")
    print(f"linearised primary: K0 = (8 f_pt + 4 T_w)/l_o = {primary.stiffness_n_per_m:.2f} N/m, "
          f"w1 = {primary.frequency_rad_s:.3f} rad/s ({primary.frequency_rad_s / 2 / math.pi:.3f}"
          f" Hz), mass ratio m_a/m_e = {study.mass_ratio:.4f}")
    columns = list(dict.fromkeys([*names, *(k for t in study.baselines for k in t.changes)]))
    head = f"{'design':18s}" + "".join(f"{c:>11s}" for c in columns)
    print(head + f"{'settling':>12s}{'mu = 0':>10s}")

    def text(seconds: float | None) -> str:
        return "never" if seconds is None else f"{seconds:.1f} s"

    for design in study.comparison.designs:
        cells = "".join(f"{getattr(design.parameters, c):11.4g}" for c in columns)
        line = (f"{design.design.label:18s}{cells}{text(design.settling_time_s):>12s}"
                f"{text(design.settling_time_without_dry_friction_s):>10s}")
        if design.uncertainty is not None:
            line += f"   {design.uncertainty.describe()}"
        print(line)
    for t in study.baselines:
        if t.note:
            print(f"  * {t.name}: {t.note}")
    print(f"units: {', '.join(f'{c} {base.unit(c)}' for c in columns)}; "
          "'mu = 0': the same design without dry friction")
    print(study.comparison.ranking_note)
