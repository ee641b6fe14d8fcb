"""The simulation's default sample rate, duration and friction velocity (SI units).

Plain constants without numba, so that a command's --help can name them and start fast.
"""

from __future__ import annotations

DEFAULT_RATE_HZ = 500.0
DEFAULT_DURATION_S = 1200.0
DEFAULT_FRICTION_VELOCITY = 1e-4
"""Velocity scale of the regularised friction law, m/s."""
