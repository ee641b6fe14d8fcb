"""`cdpr-bench simulate` from the outside: output contract, errors, plot."""

import json
import subprocess
import sys

import pytest

from analysis import Model, Parameters, simulated_settling_time
from app.cli.main import main


def run_cli(capsys, *argv):
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def test_json_has_the_documented_fields(capsys):
    code, out, _ = run_cli(capsys, "simulate", "tmd", "--json", "--set", "k_a=10")
    assert code == 0
    data = json.loads(out)
    for key in ("model", "settling_time_s", "band", "duration_s", "parameters"):
        assert key in data
    assert data["model"] == "tmd" and data["band"] == 0.05 and data["duration_s"] == 1200.0
    assert data["parameters"]["k_a"] == 10.0 and data["parameters"]["m_e"] == 0.5225
    expected = simulated_settling_time(Model.TMD, Parameters(k_a=10.0))
    assert data["settling_time_s"] == pytest.approx(expected.time_s, abs=1e-9)


def test_locked_damper_is_settled_and_every_verdict_says_why(capsys):
    """The issue's example: the damper locks with its spring loaded; about 121 s (reference)."""
    _, out, _ = run_cli(capsys, "simulate", "tmd", "--set", "m_a=0.1", "--set", "k_a=14",
                        "--stop-when-settled", "--json")
    data = json.loads(out)
    assert data["settled"] and data["settling_time_s"] == pytest.approx(121.086, abs=1e-3)
    assert data["status"] == "settled" and "locked for good" in data["settling_note"]
    _, out, _ = run_cli(capsys, "simulate", "tmd", "--duration", "349.5")
    assert "not settled" in out and "inside the band for the last" in out


def test_z0_sets_both_unless_z2_given(capsys):
    _, out, _ = run_cli(capsys, "simulate", "etmd", "--z0", "0.02", "--duration", "5", "--json")
    assert json.loads(out)["z2_0_m"] == 0.02
    _, out, _ = run_cli(capsys, "simulate", "etmd", "--z0", "0.02", "--z2-0", "0", "--duration",
                        "5", "--json")
    assert json.loads(out)["z2_0_m"] == 0.0


def test_text_output_and_not_settled(capsys):
    code, out, _ = run_cli(capsys, "simulate", "free", "--duration", "10")
    assert code == 0
    assert "not settled" in out


def test_plot_is_a_png(capsys, tmp_path):
    target = tmp_path / "tmd.png"
    code, _, _ = run_cli(capsys, "simulate", "tmd", "--duration", "20", "--plot", str(target))
    assert code == 0
    assert target.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["simulate", "tmd", "--set", "m_e=-1"], "'m_e' = -1.0 is out of range"),
        (["simulate", "tmd", "--set", "zeta=1"], "unknown parameter 'zeta'"),
        (["simulate", "tmd", "--set", "k_a"], "expected NAME=VALUE"),
        (["simulate", "tmd", "--band", "1.5"], "--band"),
        (["simulate", "tmd", "--z0", "0"], "--z0"),
        (["simulate", "tmd", "--duration", "-3"], "duration"),
        (["simulate", "tmd", "--plot", "/nonexistent/dir/x.png"], "does not exist"),
        (["simulate", "xyz"], "invalid choice"),
        (["simulate", "tmd", "--rate", "fast"], "invalid float"),
    ],
)
def test_bad_input_is_one_line_exit_2(capsys, argv, message):
    with pytest.raises(SystemExit) as exc:  # argparse errors exit; ours return
        raise SystemExit(main(argv))
    assert exc.value.code == 2
    out, err = capsys.readouterr()
    assert message in err
    assert len(err.strip().splitlines()) == 1
    assert "Traceback" not in err and out == ""


def test_console_script_from_a_fresh_process():
    ok = subprocess.run(
        [sys.executable, "-m", "app.cli", "simulate", "etmd", "--duration", "5", "--json"],
        capture_output=True, text=True, check=False,
    )
    assert ok.returncode == 0, ok.stderr
    assert json.loads(ok.stdout)["model"] == "etmd"
    bad = subprocess.run(
        [sys.executable, "-m", "app.cli", "simulate", "etmd", "--set", "mu=nan"],
        capture_output=True, text=True, check=False,
    )
    assert bad.returncode == 2 and "Traceback" not in bad.stderr and "'mu'" in bad.stderr


def test_help_explains(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["simulate", "--help"])
    assert exc.value.code == 0
    out = capsys.readouterr().out
    assert "settling time" in out and "k_c [N/m]" in out
