"""The operator's window (PySide6 + pyqtgraph): presentation only.

It drives the same ``ProtocolRunner``, backends, live buffer and report writer as ``cdpr-bench
run`` (``app.run_setup``); the acquisition runs in a plain worker thread that the window polls
from a timer. ``window`` is a shell that composes one widget per panel and tab; ``presenter``
(no Qt) decides the run state, what is enabled in it and what the operator reads. Qt is imported
only by the modules of this package that need it, and only when ``cdpr-bench gui`` runs.
"""
