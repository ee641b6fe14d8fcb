"""``cdpr-bench gui`` on the command line: Qt only when it runs, one-line refusals."""

import importlib.util
import subprocess
import sys
from pathlib import Path

from app.cli.main import main

ROOT = Path(__file__).parent.parent


def test_the_command_line_does_not_import_qt():
    code = "import sys, app.cli.main; app.cli.main.build_parser(); print('PySide6' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True, cwd=ROOT)
    assert out.stdout.strip() == "False"


def test_without_pyside6_it_says_how_to_install_it(monkeypatch, capsys):
    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec",
                        lambda name, *a: None if name == "PySide6" else real(name, *a))
    assert main(["gui", "--simulated-hardware"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "pip install -e '.[gui]'" in err


def test_bad_arguments_are_refused_before_any_window(tmp_path, capsys):
    shot = tmp_path / "shot.png"
    shot.write_bytes(b"")
    assert main(["gui", "--simulated-hardware", "--screenshot", str(shot)]) == 2
    assert "already exists" in capsys.readouterr().err
    assert main(["gui", "--open", str(tmp_path / "missing.h5")]) == 2
    assert "no such file" in capsys.readouterr().err
    bad = tmp_path / "bad.toml"
    bad.write_text("[protocol]\n")
    assert main(["gui", "--simulated-hardware", "--protocol", str(bad)]) == 2
    assert "bad.toml" in capsys.readouterr().err
    assert main(["gui", "--backend", "ni", "--fault", "device_lost@3"]) == 2
    assert "simulated bench" in capsys.readouterr().err


def test_started_outside_the_checkout_the_window_lists_the_checkouts_protocols(tmp_path,
                                                                              monkeypatch):
    import argparse

    from app.cli.commands.gui import _protocols_dir

    monkeypatch.chdir(tmp_path)
    folder = _protocols_dir(argparse.Namespace(protocols=None))
    assert (folder / "tmd.toml").is_file() and (folder / "free.toml").is_file()
