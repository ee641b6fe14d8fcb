"""The bench application: protocols, the run set-up and runner, reports, batch work; driven by
the command line (``app.cli``) and the operator's window (``app.gui``)."""

__version__ = "0.1.0"
"""The software version (pyproject.toml reads it from here), written into every recording."""
