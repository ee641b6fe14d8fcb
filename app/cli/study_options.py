"""Options shared by the design-study commands (sweep, tune): base parameters, release, band."""

from __future__ import annotations

import argparse
import math

from app.cli.parameters_file import add_parameters_options, assigned_names, load_identified
from app.errors import UsageError
from app.limits import MAX_RELEASE_M, MAX_SIMULATED_S

DEFAULT_RELEASE_M = 0.03
DEFAULT_BAND = 0.05
DEFAULT_DURATION_S = 1200.0


def add_study_options(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--set", dest="assignments", action="append", default=[],
                        metavar="NAME=VALUE", help="fix one parameter (SI units); repeatable")
    add_parameters_options(parser)
    parser.add_argument("--z0", type=float, default=DEFAULT_RELEASE_M, metavar="M",
                        help="release displacement of both degrees of freedom, m (default "
                             f"{DEFAULT_RELEASE_M:g})")
    parser.add_argument("--band", type=float, default=DEFAULT_BAND, metavar="FRAC",
                        help=f"settling band, fraction of |z1(0)| (default {DEFAULT_BAND:g})")
    parser.add_argument("--duration", type=float, default=DEFAULT_DURATION_S, metavar="S",
                        help=f"longest simulated time per point, s (default "
                             f"{DEFAULT_DURATION_S:g}, at most {MAX_SIMULATED_S:g})")
    parser.add_argument("--progress", action="store_true",
                        help="show the progress bar on stderr even when it is not a terminal")


def check_release(flag: str, value: float | None) -> None:
    """A release displacement flag (m): finite, within what the bench applies; a hint for mm."""
    if value is not None and not (math.isfinite(value) and abs(value) <= MAX_RELEASE_M):
        hint = (f" (did you mean {flag} {value / 1e3:g}, i.e. {value:g} mm?)"
                if abs(value) / 1e3 <= MAX_RELEASE_M else "")
        raise UsageError(f"{flag} {value:g}: displacements are in metres, at most "
                         f"{MAX_RELEASE_M:g} m{hint}")


def check_study_options(args: argparse.Namespace) -> None:
    if not math.isfinite(args.z0) or args.z0 == 0.0:
        raise UsageError(f"--z0 {args.z0:g}: must be a non-zero displacement in m")
    check_release("--z0", args.z0)
    if not 0.0 < args.band < 1.0:
        raise UsageError(f"--band {args.band}: must be a fraction in (0, 1)")
    if not 0.0 < args.duration <= MAX_SIMULATED_S:
        raise UsageError(f"--duration {args.duration}: must be in (0, {MAX_SIMULATED_S:g}] s")


def base_parameters(args: argparse.Namespace, varied: list[str]):
    """Table 1, then ``--parameters``, then ``--set``; and the identified values still uncertain
    (those neither set nor ``varied``), or None."""
    from analysis import ParameterError, Parameters

    fixed = assigned_names(args.assignments)
    clash = sorted(set(fixed) & set(varied))
    if clash:
        raise UsageError(f"{clash[0]} is both fixed (--set) and varied")
    identified = load_identified(args)
    try:
        base = Parameters()
        if identified is not None:
            base = base.replace(**identified.as_dict())
            identified = identified.without(fixed + varied)
        base = base.with_assignments(args.assignments)
    except ParameterError as err:
        raise UsageError(str(err)) from err
    return base, identified
