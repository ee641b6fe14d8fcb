"""``cdpr-bench simulate``: one simulated release of one model, its settling time and a plot."""

from __future__ import annotations

import argparse
import json
import math

from analysis import DEFAULT_BAND, Friction, Model, Parameters
from analysis.simulation_defaults import (
    DEFAULT_DURATION_S,
    DEFAULT_FRICTION_VELOCITY,
    DEFAULT_RATE_HZ,
)
from app import __version__
from app.cli.option_types import output_path, seed_number
from app.cli.parameters_file import add_parameters_options
from app.cli.study_options import (
    DEFAULT_RELEASE_M,
    add_uncertainty_options,
    base_parameters,
    check_release,
    limits_from_args,
    uncertainty_from_args,
)
from app.errors import EXIT_OK, UsageError
from app.limits import MAX_RELEASE_M, MAX_SAMPLES, MAX_SIMULATED_S, NYQUIST_FACTOR
from app.outputs import PLOT_FORMATS, check_new_file


def register(commands: argparse._SubParsersAction) -> None:
    p = commands.add_parser(
        "simulate",
        help="simulate one release of a model and report its settling time",
        description=(
            "Simulate the free decay of the end effector after a release (paper eq. 15, 25-26, "
            "31-32) with exact stick-slip friction, and report the settling time: the last time "
            "|z1| exceeds BAND x |z1(0)|. Parameters default to the paper's Table 1 (SI units)."
        ),
        epilog=(
            "parameters: " + ", ".join(f"{n} [{Parameters.unit(n)}]" for n in Parameters.names())
            + ".  example: cdpr-bench simulate tmd --set k_a=10 --z0 0.02 --plot tmd.png"
        ),
    )
    p.add_argument("model", choices=[m.value for m in Model], help="no damper, TMD or ETMD")
    p.add_argument(
        "--set", dest="assignments", action="append", default=[], metavar="NAME=VALUE",
        help="change one parameter (SI units); repeatable",
    )
    add_parameters_options(p)
    p.add_argument("--z0", type=float, default=DEFAULT_RELEASE_M, metavar="M",
                   help="initial displacement of both degrees of freedom, m, non-zero, "
                        f"|z0| <= {MAX_RELEASE_M:g} (default {DEFAULT_RELEASE_M:g})")
    p.add_argument("--z2-0", type=float, default=None, metavar="M",
                   help="initial displacement of the damper mass, m (default: --z0; "
                        "tmd and etmd only)")
    p.add_argument("--duration", type=float, default=DEFAULT_DURATION_S, metavar="S",
                   help=f"simulated time, s, at most {MAX_SIMULATED_S:g} "
                        f"(default {DEFAULT_DURATION_S:g})")
    p.add_argument("--rate", type=float, default=DEFAULT_RATE_HZ, metavar="HZ",
                   help=f"output sample rate, Hz: above {NYQUIST_FACTOR:g} x the system's "
                        f"highest natural frequency, duration x rate <= {MAX_SAMPLES:.0e} "
                        f"samples (default {DEFAULT_RATE_HZ:g})")
    p.add_argument("--band", type=float, default=DEFAULT_BAND, metavar="FRAC",
                   help=f"settling band as a fraction of |z1(0)| (default {DEFAULT_BAND:g})")
    p.add_argument("--friction", choices=[f.value for f in Friction], default="exact",
                   help="dry friction: exact stick-slip (default) or the regularised tanh law")
    p.add_argument("--friction-velocity", type=float, default=None, metavar="M_S",
                   help="velocity scale of the regularised law, m/s (--friction regularised "
                        f"only; default {DEFAULT_FRICTION_VELOCITY:g})")
    p.add_argument("--stop-when-settled", action="store_true",
                   help="stop as soon as a proof (energy bound, locked damper) shows the band is "
                   "never left again")
    add_uncertainty_options(p)
    p.add_argument("--seed", type=seed_number, default=None, metavar="N",
                   help="seed of --draws and of the --parameters draws per sample, from 0 to "
                        "2**32 - 1 (default 0; in --json)")
    p.add_argument("--plot", type=output_path, metavar="FILE.png",
                   help="draw z1 (and z2) against time with the band into a new file (.png, "
                        ".pdf, .svg, ...; never overwritten)")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of text")
    p.set_defaults(run=run)


def check_arguments(args: argparse.Namespace, model: Model):
    """Every argument checked before any computing; returns the parameters and the identified
    values still uncertain (None without --parameters)."""
    from analysis.simulation import highest_frequency

    params, identified = base_parameters(args, [])
    unused = [text for text in args.assignments
              if text.partition("=")[0].strip() not in model.parameter_names]
    if unused:
        raise UsageError(f"--set {unused[0]}: the {model.value} model does not use it (it uses "
                         f"{', '.join(model.parameter_names)})")
    if not 0.0 < args.band < 1.0:
        raise UsageError(f"--band {args.band:g}: must be a fraction in (0, 1)")
    if not math.isfinite(args.z0) or args.z0 == 0.0:
        raise UsageError(f"--z0 {args.z0:g}: must be a non-zero displacement in m")
    for flag, value in (("--z0", args.z0), ("--z2-0", args.z2_0)):
        check_release(flag, value)
    if args.z2_0 is not None and not model.has_damper:
        raise UsageError("--z2-0: the free model has no damper mass")
    if args.friction_velocity is not None:
        if Friction(args.friction) is not Friction.REGULARISED:
            raise UsageError("--friction-velocity: only the regularised law has a velocity "
                             "scale (add --friction regularised)")
        if not (math.isfinite(args.friction_velocity) and args.friction_velocity > 0):
            raise UsageError(f"--friction-velocity {args.friction_velocity:g}: must be > 0 m/s")
    if not (math.isfinite(args.duration) and 0 < args.duration <= MAX_SIMULATED_S):
        raise UsageError(f"--duration {args.duration:g}: must be in (0, {MAX_SIMULATED_S:g}] s")
    if not (math.isfinite(args.rate) and args.rate > 0):
        raise UsageError(f"--rate {args.rate:g}: must be > 0 Hz")
    amplitude = max(abs(args.z0), abs(args.z2_0 or 0.0))
    nyquist = NYQUIST_FACTOR * highest_frequency(model, params, amplitude)
    if args.rate <= nyquist:
        nominal = NYQUIST_FACTOR * highest_frequency(model, Parameters(), amplitude)
        if args.rate > nominal:  # Table 1 would be sampled well: the changed values are the cause
            changed = " ".join([f"--set {a}" for a in args.assignments]
                               + ([f"--parameters {args.parameters}"] if args.parameters else []))
            raise UsageError(f"{changed}: gives a highest natural frequency of "
                             f"{nyquist / NYQUIST_FACTOR:.3g} Hz (Table 1: "
                             f"{nominal / NYQUIST_FACTOR:.3g} Hz), above the Nyquist limit of "
                             f"--rate {args.rate:g}; check the values and their SI units")
        raise UsageError(f"--rate {args.rate:g}: below the Nyquist rate {nyquist:.3g} Hz of "
                         f"this system (highest natural frequency {nyquist / NYQUIST_FACTOR:.3g}"
                         " Hz, set by the masses and stiffnesses); the samples would alias the "
                         "oscillation")
    if args.duration * args.rate > MAX_SAMPLES:
        raise UsageError(f"--duration {args.duration:g} x --rate {args.rate:g}: "
                         f"{args.duration * args.rate:.3g} samples, at most {MAX_SAMPLES:.0e}")
    if args.plot is not None:
        check_new_file(args.plot, "--plot", PLOT_FORMATS)
    return params, identified


def check_distribution(args: argparse.Namespace, model: Model, params: Parameters, identified):
    """The uncertainty (None without --over / --draws / --protocol) and the limits, checked."""
    uncertainty = uncertainty_from_args(args, model, params, identified, [], rate=args.rate,
                                        seed=0 if args.seed is None else args.seed)
    limits = limits_from_args(args)
    if uncertainty is None:
        if args.seed is not None:
            raise UsageError("--seed: seeds the samples of a distribution; give --over (or "
                             "--protocol) with it")
        if limits.any:
            raise UsageError("--limit: judged over a distribution; give --over (or --protocol)")
        return None, limits
    if Friction(args.friction) is not Friction.EXACT:
        raise UsageError("--over: the distribution is computed with the exact stick-slip "
                         "friction; leave out --friction regularised")
    if args.z2_0 is not None:
        raise UsageError("--over: every sample releases both degrees of freedom from its z0; "
                         "leave out --z2-0")
    return uncertainty, limits


def run(args: argparse.Namespace) -> int:
    from analysis.simulated_release import simulate_release
    from analysis.simulation import SimulationError

    model = Model(args.model)
    params, identified = check_arguments(args, model)
    uncertainty_over, limits = check_distribution(args, model, params, identified)
    try:
        release = simulate_release(
            model, params, z1_0=args.z0, z2_0=args.z2_0, duration=args.duration,
            rate=args.rate, band=args.band, friction=Friction(args.friction),
            friction_velocity=args.friction_velocity or DEFAULT_FRICTION_VELOCITY,
            stop_when_settled=args.stop_when_settled, identified=identified,
            samples=args.samples,
        )
    except SimulationError as err:
        raise UsageError(str(err)) from err
    trajectory, settling, uncertainty = release.trajectory, release.settling, release.uncertainty
    robust = None
    if uncertainty_over is not None:
        from analysis.settling_distribution import robust_settling

        robust = robust_settling(model, params, uncertainty_over.samples(params), z1_0=args.z0,
                                 limits=limits, band=args.band, duration=args.duration,
                                 rate=args.rate)
    if args.plot is not None:
        from app.plots import DecayCurve, plot_decay

        curves = [DecayCurve(trajectory.t, trajectory.z1, "z1 end effector")]
        if trajectory.z2 is not None:
            curves.append(DecayCurve(trajectory.t, trajectory.z2, "z2 damper mass"))
        plot_decay(args.plot, curves, settling, f"{model.value} (simulated)")

    result = {
        "model": model.value,
        "settling_time_s": settling.time_s if settling.settled else None,
        "settled": settling.settled,
        "settling_note": settling.note,
        "band": args.band,
        "band_m": settling.threshold_m,
        "duration_s": trajectory.duration,
        "status": trajectory.status.value,
        "rate_hz": args.rate,
        "z1_0_m": args.z0,
        "z2_0_m": None if not model.has_damper else (
            args.z0 if args.z2_0 is None else args.z2_0
        ),
        "friction": trajectory.friction.value,
        "stick_slip_switches": trajectory.switches,
        "parameters": params.as_dict(),
        "parameters_file": str(args.parameters) if args.parameters is not None else None,
        "settling_time_95_s": (None if uncertainty is None
                               else [uncertainty.low_s, uncertainty.high_s]),
        "uncertainty_method": None if uncertainty is None else "sampling",
        "uncertainty_samples": None if uncertainty is None else uncertainty.samples,
        "plot": str(args.plot) if args.plot is not None else None,
        "software_version": __version__,
        "distribution": None if robust is None else robust.distribution.as_dict(),
        "uncertain": None if uncertainty_over is None else list(uncertainty_over.names),
        "seed": None if uncertainty_over is None else uncertainty_over.seed,
        "limits": limits.as_dict(),
        "limits_broken": None if robust is None else [b.describe() for b in robust.broken],
        "warning": None if robust is None else (robust.warning() or None),
    }
    if args.json:
        print(json.dumps(result, indent=2))
    else:
        when = f"{settling.time_s:.2f} s" if settling.settled else "not settled"
        print(f"model          {model.value} ({trajectory.friction.value} friction)")
        print(f"release        z1 = {args.z0 * 1e3:g} mm, simulated {trajectory.duration:g} s "
              f"({trajectory.status.value})")
        band = f"band ±{args.band:.0%} = {settling.threshold_m * 1e3:.3f} mm"
        print(f"settling time  {when} ({band})")
        print(f"verdict        {settling.note}")
        if uncertainty is not None:
            print(f"uncertainty    {uncertainty.describe()}, sampling the covariance of "
                  f"{', '.join(identified.names)} from {args.parameters}")
        if robust is not None:
            _print_distribution(robust, uncertainty_over)
        if args.plot is not None:
            print(f"plot           {args.plot}")
    return EXIT_OK


def _print_distribution(robust, uncertainty) -> None:
    """The distribution over the uncertain quantities, its worst sample, limits and warning."""
    dist = robust.distribution
    over = ", ".join(f"{r.name} {r.low:g} to {r.high:g}" + (f" ({r.n})" if r.n else "")
                     for r in uncertainty.ranges)
    how = (f"{uncertainty.draws} Latin-hypercube draws (seed {uncertainty.seed})"
           if uncertainty.draws
           else "a full-factorial grid")
    drawn = (f", identified {', '.join(uncertainty.identified.names)} drawn per sample"
             if uncertainty.identified is not None and uncertainty.identified.names else "")
    print(f"over           {over}: {how}{drawn}")
    print(f"distribution   {dist.describe()}")
    worst = ", ".join(f"{k} = {v:.4g}" for k, v in dist.worst.items() if k != "settling_time_s")
    seconds = dist.worst["settling_time_s"]
    print(f"worst sample   {worst}: "
          + ("never settled" if seconds == float("inf") else f"{seconds:.2f} s"))
    print(f"stroke         largest |z2 - z1| {dist.stroke_m * 1e3:.1f} mm")
    for broken in robust.broken:
        print(f"limit broken   {broken.describe()}")
    if robust.warning():
        print(f"warning        {robust.warning()}")
