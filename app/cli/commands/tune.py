"""``cdpr-bench tune``: the damper settings of shortest settling time, beside the classical
linear tunings, all simulated with the nonlinear model and dry friction."""

from __future__ import annotations

import argparse
import json
import math

from app.cli.executor_options import add_executor_options, executor_choice
from app.cli.study_options import add_study_options, base_parameters, check_study_options
from app.errors import EXIT_OK, UsageError
from app.executors import open_executor

DEFAULT_EVALUATIONS = 400


def register(commands: argparse._SubParsersAction) -> None:
    p = commands.add_parser(
        "tune",
        help="minimise the settling time over damper parameters; compare classical tunings",
        description=(
            "Global minimisation of the simulated settling time over the --vary parameters "
            "(a coarse grid, then scipy's differential evolution seeded with its best points), "
            "beside Den Hartog's tuning and the free-decay optimum of the linearised system "
            "(for the ETMD through the load resistance R_l), each simulated with the nonlinear "
            "model, with its dry friction and without (mu = 0)."
        ),
        epilog="example: cdpr-bench tune tmd --vary m_a,k_a --bounds k_a=4:30 --json",
    )
    p.add_argument("model", choices=["tmd", "etmd"], help="TMD or ETMD")
    p.add_argument("--vary", required=True, metavar="NAME,NAME",
                   help="comma-separated parameters to optimise (one to four)")
    p.add_argument("--bounds", action="append", default=[], metavar="NAME=LO:HI",
                   help="search range of a varied parameter (SI); defaults: m_a 0.01:0.2, "
                        "k_a 2:40, b_a 0:1, mu 0:0.2, C_em 0:10, R_l 0:200")
    p.add_argument("--max-evaluations", type=int, default=DEFAULT_EVALUATIONS, metavar="N",
                   help=f"simulations in all, grid included (default {DEFAULT_EVALUATIONS}, at "
                        "most 20000)")
    p.add_argument("--grid-points", type=int, default=None, metavar="N",
                   help="coarse-grid points per varied parameter (default: about 50 in all)")
    p.add_argument("--seed", type=int, default=1, help="seed of the optimiser (default 1)")
    add_study_options(p)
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
    from analysis.grid import GridError, check_point_cost
    from analysis.simulation import DEFAULT_RATE_HZ
    from analysis.sweep import PointStatus, evaluate_point
    from analysis.tuning import check_bounds, classical_tunings, linear_primary, tune

    where = executor_choice(args)
    check_study_options(args)
    names = [n.strip() for n in args.vary.split(",") if n.strip()]
    if not 1 <= len(names) <= 4 or len(set(names)) != len(names):
        raise UsageError(f"--vary {args.vary}: one to four different parameter names")
    if not 1 <= args.max_evaluations <= 20_000:
        raise UsageError(f"--max-evaluations {args.max_evaluations}: must be from 1 to 20000")
    if args.grid_points is not None and not 2 <= args.grid_points <= 100:
        raise UsageError(f"--grid-points {args.grid_points}: must be from 2 to 100")
    model = Model(args.model)
    bounds = _bounds(args, names)
    base, identified = base_parameters(args, names)
    try:
        check_bounds(model, bounds)
        check_point_cost(model, base, bounds, z1_0=args.z0, duration=args.duration,
                         rate=DEFAULT_RATE_HZ)
        grid_size = (args.grid_points or max(3, round(50 ** (1 / len(names))))) ** len(names)
        if grid_size > args.max_evaluations:
            raise GridError(f"the coarse grid ({grid_size} points) exceeds --max-evaluations "
                            f"{args.max_evaluations}")
        baselines = classical_tunings(model, base)
    except GridError as err:
        raise UsageError(str(err)) from err
    options = {"z1_0": args.z0, "band": args.band, "duration": args.duration}

    from app.cli.terminal import CountProgress

    bar = CountProgress("evaluations", force=args.progress)
    try:
        if where.in_process:
            result = tune(model, base, bounds, grid_points=args.grid_points,
                          max_evaluations=args.max_evaluations, seed=args.seed, progress=bar,
                          **options)
        else:
            with open_executor(where) as workers:
                result = tune(model, base, bounds, executor=workers.executor,
                              workers=workers.count, grid_points=args.grid_points,
                              max_evaluations=args.max_evaluations, seed=args.seed,
                              progress=bar, **options)
    finally:
        bar.finish()

    reference = "Table 1" if args.parameters is None else "identified bench"
    designs = [(reference, {}), ("optimum", result.best.parameters),
               ("coarse-grid best", result.grid_best.parameters)]
    designs += [(t.name if t.feasible else f"{t.name} *", t.changes) for t in baselines]
    rows = []
    for label, changes in designs:
        p = base.replace(**changes)
        with_friction = evaluate_point(model, p, **options)
        without = evaluate_point(model, p.replace(mu=0.0), **options)
        uncertainty = None
        # the design's own settings are not uncertain
        uncertain = identified.without(list(changes)) if identified is not None else None
        if uncertain is not None and uncertain.names:
            from analysis.uncertainty import settling_uncertainty

            uncertainty = settling_uncertainty(model, p, uncertain, samples=args.samples,
                                               **options)
        rows.append((label, changes, with_friction, without, uncertainty))

    def seconds(point) -> float | None:
        return point.settling_time_s if point.status is PointStatus.SETTLED else None

    def ranking(column: int) -> list[str]:
        keyed = [(r[column].settling_time_s if r[column].status is PointStatus.SETTLED
                  else math.inf, r[0]) for r in rows]
        return [label for _, label in sorted(keyed)]

    primary = linear_primary(base)
    note = _ranking_note(ranking(2), ranking(3))
    if args.json:
        def entry(row, tuning=None):
            _, changes, with_friction, without, uncertainty = row
            out = {"parameters": changes, "settling_time_s": seconds(with_friction),
                   "settling_time_without_dry_friction_s": seconds(without)}
            if uncertainty is not None:
                out["uncertainty_95_s"] = [uncertainty.low_s, uncertainty.high_s]
            if tuning is not None:
                out.update(name=tuning.name, frequency_ratio=tuning.frequency_ratio,
                           damping_ratio=tuning.damping_ratio,
                           viscous_n_s_per_m=tuning.viscous_n_s_per_m,
                           feasible=tuning.feasible, note=tuning.note)
            return out

        summary = {
            "model": model.value, "vary": names, "bounds": {n: list(b) for n, b in bounds.items()},
            "best": entry(rows[1]),
            "grid_best": entry(rows[2]),
            "reference": dict(entry(rows[0]), name=rows[0][0]),
            "baselines": [entry(row, t) for row, t in zip(rows[3:], baselines, strict=True)],
            "evaluations": [{"parameters": e.parameters,
                             "settling_time_s": e.settling_time_s
                             if e.status is PointStatus.SETTLED else None,
                             "status": e.status.name.lower()} for e in result.evaluations],
            "linearised_primary": {"stiffness_n_per_m": primary.stiffness_n_per_m,
                                   "frequency_rad_s": primary.frequency_rad_s,
                                   "mass_ratio": base.m_a / base.m_e},
            "uncertainty_method": None if identified is None else "sampling",
            "ranking_note": note, "message": result.message,
            "band": args.band, "z1_0_m": args.z0, "duration_s": args.duration,
            "parameters": base.as_dict(),
        }
        print(json.dumps(summary, indent=2))
        return EXIT_OK

    print(f"{model.value} tuning of {', '.join(names)}: {len(result.evaluations)} simulations "
          f"({result.message}); band {args.band:.0%}, z1(0) = {args.z0 * 1e3:g} mm")
    print(f"linearised primary: K0 = (8 f_pt + 4 T_w)/l_o = {primary.stiffness_n_per_m:.2f} N/m, "
          f"w1 = {primary.frequency_rad_s:.3f} rad/s ({primary.frequency_rad_s / 2 / math.pi:.3f}"
          f" Hz), mass ratio m_a/m_e = {base.m_a / base.m_e:.4f}")
    columns = list(dict.fromkeys([*names, *(k for t in baselines for k in t.changes)]))
    head = f"{'design':18s}" + "".join(f"{c:>11s}" for c in columns)
    print(head + f"{'settling':>12s}{'mu = 0':>10s}")
    for label, changes, with_friction, without, uncertainty in rows:
        p = base.replace(**changes)
        cells = "".join(f"{getattr(p, c):11.4g}" for c in columns)

        def text(point):
            return (f"{point.settling_time_s:.1f} s" if point.status is PointStatus.SETTLED
                    else "never")

        line = f"{label:18s}{cells}{text(with_friction):>12s}{text(without):>10s}"
        if uncertainty is not None:
            line += f"   {uncertainty.describe()}"
        print(line)
    for t in baselines:
        if t.note:
            print(f"  * {t.name}: {t.note}")
    print(f"units: {', '.join(f'{c} {base.unit(c)}' for c in columns)}; "
          "'mu = 0': the same design without dry friction")
    print(note)
    return EXIT_OK


def _ranking_note(with_friction: list[str], without: list[str]) -> str:
    a, b = " < ".join(with_friction), " < ".join(without)
    if with_friction == without:
        return f"ranking (shortest first), with and without dry friction alike: {a}"
    return (f"dry friction changes the ranking (shortest first): with it {a}; "
            f"without it (mu = 0) {b}")
