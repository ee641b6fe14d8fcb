"""What a test needs from its environment: optional packages, a Qt platform, facts of the host.

Outside CI a missing optional package skips the tests that need it. Under ``CI=1`` (set by
``.ci/run``) it fails them: CI must never pass by skipping a whole area (the window, the NI
backend, Dask). The only skips CI accepts are ``environment_fact`` ones, which name a property
of the host that no installation can change (not root, a driver installed); the conftest turns
every other skip into a failure.
"""

from __future__ import annotations

import importlib
import os
import subprocess
import sys
from types import ModuleType
from typing import NoReturn

import pytest

IN_CI = os.environ.get("CI", "").lower() not in ("", "0", "false", "no")
ENVIRONMENT_FACT = "environment fact: "
"""Prefix of the reason of a skip that CI accepts."""


def missing(what: str) -> NoReturn:
    """Skip (fail under CI) the calling test or module for lack of ``what``."""
    if IN_CI:
        pytest.fail(f"CI=1: {what} is missing; CI runs every area of the suite", pytrace=False)
    pytest.skip(f"needs {what}", allow_module_level=True)


def need(module: str) -> ModuleType:
    """Import ``module``, or skip (fail under CI) the calling test or module."""
    try:
        return importlib.import_module(module)
    except ImportError as err:
        why = str(err)
    missing(f"{module} ({why})")


QT_CHECK = "from PySide6 import QtWidgets; QtWidgets.QApplication([]); print('ok')"


def need_qt() -> None:
    """PySide6, pyqtgraph, pytest-qt and a Qt platform that opens (QT_QPA_PLATFORM)."""
    for module in ("PySide6.QtWidgets", "pyqtgraph", "pytestqt"):
        need(module)
    # a platform plugin that cannot load aborts the process: try it in a child
    opened = subprocess.run([sys.executable, "-c", QT_CHECK], capture_output=True, text=True,
                            check=False, timeout=120)
    if opened.stdout.strip() != "ok":
        platform = os.environ.get("QT_QPA_PLATFORM", "the default")
        last = (opened.stderr.strip().splitlines() or ["no message"])[-1]
        missing(f"the Qt platform {platform!r} ({last})")


def environment_fact(reason: str) -> NoReturn:
    """Skip the calling test for a fact of the host (accepted under CI); ``reason`` names it."""
    pytest.skip(ENVIRONMENT_FACT + reason)
