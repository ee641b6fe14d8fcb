"""Local refinement of a design: a (1+1)-CMA evolution strategy in the unit box.

Igel, Suttorp and Hansen (GECCO 2006), "A computationally efficient covariance matrix update
and a (1+1)-CMA for evolution strategies": one offspring a step, ``x + sigma A z`` with ``A``
the Cholesky factor of the covariance ``C``; the step size follows the smoothed success rate
(target 2/11) and ``C`` learns the direction of successful steps, so the search follows a
narrow oblique valley (a robust settling time's) that a coordinate search would zigzag across.

Its only decision is whether an offspring is no worse than its parent, so an objective may stop
computing as soon as a value provably exceeds the parent's (``above``): the same steps, the
same result, less work. An offspring outside the box fails without being evaluated.

>>> import math
>>> def f(u, above):  # a valley along u0 = u1, its floor at (0.7, 0.7)
...     return 100 * (u[0] - u[1]) ** 2 + (u[0] - 0.7) ** 2
>>> r = refine(f, [0.2, 0.3], f([0.2, 0.3], math.inf), evaluations=400, seed=1)
>>> [round(v, 2) for v in r.x], r.value < 1e-6
([0.7, 0.7], True)
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

SIGMA_START = 0.02
"""First step size, a share of each parameter's range."""
SIGMA_RESTART = 1e-4
"""Once the steps' largest standard deviation (``sigma`` times the root of the covariance's
largest eigenvalue) falls below this share of each range (a local floor), the search starts
again from the best with ``sigma`` and its covariance scaled to a largest eigenvalue of one (the
direction it learned kept), until its evaluations are spent."""
SUCCESS_TARGET = 2.0 / 11.0
SUCCESS_THRESHOLD = 0.44
"""Above this success rate the covariance update leaves the evolution path out (stalling)."""


@dataclass(frozen=True)
class Refinement:
    """Where a refinement ended: the point (unit box), its value, the objective's evaluations,
    the improvements (no worse offspring) and the restarts."""

    x: tuple[float, ...]
    value: float
    evaluations: int
    improvements: int
    restarts: int


def refine(objective: Callable[[Sequence[float], float], float], x0: Sequence[float],
           value0: float, *, evaluations: int, seed: int = 1,
           sigma: float = SIGMA_START) -> Refinement:
    """Minimise ``objective(u, above)`` from ``x0`` (value ``value0``) over the unit box with at
    most ``evaluations`` calls; ``objective`` may return any value above ``above`` once it
    proves its value exceeds it (the offspring then fails, as it would with the exact value)."""
    rng = np.random.default_rng(seed)
    d = len(x0)
    damping, c_success = 1.0 + d / 2.0, 1.0 / 12.0
    c_path, c_cov = 2.0 / (d + 2.0), 2.0 / (d * d + 6.0)
    x, value = np.array(x0, dtype=float), float(value0)
    cov, path, success = np.eye(d), np.zeros(d), SUCCESS_TARGET
    used = improvements = restarts = 0
    start_sigma = sigma
    while used < evaluations:
        largest = np.linalg.eigvalsh(cov)[-1]
        if sigma * math.sqrt(largest) < SIGMA_RESTART:
            sigma, path, success = start_sigma, np.zeros(d), SUCCESS_TARGET
            cov = cov / largest
            restarts += 1
        step = np.linalg.cholesky(cov) @ rng.standard_normal(d)
        trial = x + sigma * step
        inside = bool(np.all((trial >= 0.0) & (trial <= 1.0)))
        trial_value = objective(trial.tolist(), value) if inside else math.inf
        used += inside
        better = trial_value <= value
        success = (1.0 - c_success) * success + c_success * better
        sigma *= math.exp((success - SUCCESS_TARGET) / (damping * (1.0 - SUCCESS_TARGET)))
        if not better:
            continue
        x, value, improvements = trial, trial_value, improvements + 1
        if success < SUCCESS_THRESHOLD:
            path = (1.0 - c_path) * path + math.sqrt(c_path * (2.0 - c_path)) * step
            cov = (1.0 - c_cov) * cov + c_cov * np.outer(path, path)
        else:
            path = (1.0 - c_path) * path
            cov = (1.0 - c_cov) * cov + c_cov * (np.outer(path, path)
                                                 + c_path * (2.0 - c_path) * cov)
    return Refinement(tuple(x.tolist()), value, used, improvements, restarts)
