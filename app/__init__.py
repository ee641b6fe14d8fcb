"""What people run: the command line, the protocol runner, reports and the GUI."""

__version__ = "0.1.0"
"""The software version (pyproject.toml reads it from here), written into every recording."""
