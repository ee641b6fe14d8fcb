"""Bounds on every count, size and duration a command line or a protocol file sets.

Plain constants (no imports), so that any command can check its input before loading anything
heavy. docs/cli.md and docs/protocols.md state the same numbers. The bench's own longest
record is ``daq.limits.MAX_DURATION_S``.
"""

from __future__ import annotations

MAX_REPETITIONS = 100
"""Repetitions of one protocol (the paper runs three)."""
MAX_PROTOCOLS = 100
"""Protocol files in one ``run``."""
MAX_NAME_CHARS = 64
"""A protocol's name (it becomes part of file names)."""
MAX_TITLE_CHARS = 200
"""A protocol's title (one line in reports)."""
MAX_DESCRIPTION_CHARS = 2000
MIN_RELEASE_M = 0.005
MAX_RELEASE_M = 0.15
"""Release displacement, m: the lasers' range is 300 mm, the cables' linear range far less."""
MAX_RELEASE_TIMEOUT_S = 3600.0
"""How long a run waits for the operator's release."""
MAX_SIMULATED_S = 7200.0
"""Simulated time of one release (``simulate``, ``sweep``, ``tune``), s (like the bench's
longest record)."""
MAX_SAMPLES = 20_000_000
"""Samples of one simulated record (duration x rate): 160 MB per channel."""
NYQUIST_FACTOR = 2.0
"""A sample rate must exceed this many times the system's highest natural frequency."""
MAX_OPERATOR_CHARS = 80
"""The operator's name (one line)."""
MAX_NOTE_CHARS = 1000
"""The note on a run."""
MIN_SPEED_FACTOR = 0.01
"""Slowest pace of the simulated bench, as a factor of real time."""
