"""A design released over the hold tolerance (z0 +- HOLD_TOLERANCE, seven releases): what a
nominal study (``tune`` without an uncertainty, a plain ``sweep``) says about the tail of the
design it recommends."""

from __future__ import annotations

from analysis import Model, Parameters
from analysis.settling_distribution import (
    RELEASE,
    RobustSettling,
    UncertainRange,
    Uncertainty,
    robust_settling,
)
from app.protocol import HOLD_TOLERANCE

TOLERANCE_RELEASES = 7


def hold_tolerance_settling(model: Model, parameters: Parameters,
                            options: dict[str, float]) -> RobustSettling:
    """``parameters`` released nominally and over the hold tolerance about ``options["z1_0"]``
    (``options``: the study's z1_0, band, duration, rate); its ``warning()`` says when the
    design is fragile."""
    options = dict(options)
    z0 = options.pop("z1_0")
    tolerance = HOLD_TOLERANCE * abs(z0)
    samples = Uncertainty((UncertainRange(RELEASE, z0 - tolerance, z0 + tolerance,
                                          TOLERANCE_RELEASES),)).samples()
    return robust_settling(model, parameters, samples, z1_0=z0, **options)
