"""The budget of one identification fit; a module of its own so that ``identify --help`` can name
it without importing scipy and numba."""

MAX_EVALUATIONS = 2000
"""Default budget of one fit: this many model evaluations, and this many times the integration
steps of one evaluation at the starting values (a fit that wanders where the model is stiffer
spends its budget sooner). Measured fits of Table 1: 60 to 66 evaluations on a 3 s
recording, 157 (1.3e7 steps) on four 1200 s runs."""
MAX_FIT_STEPS = 1_000_000_000
"""Integration steps no fit exceeds, whatever its budget (a few minutes of one core)."""
