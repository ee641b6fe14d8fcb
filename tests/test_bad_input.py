"""Input that cannot be right is refused in one line naming the flag or key, before computing.

Classes of input, not single examples: units, offsets, sizes and every damper parameter are
looped over.
"""

import math
import re
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from nptdms import ChannelObject, TdmsWriter

from analysis import Model, Parameters, simulate
from analysis.simulation import highest_frequency
from app.cli.main import main
from daq.reader import open_recording

ROOT = Path(__file__).parent.parent
DAMPER_PARAMETERS = ("m_a", "k_a", "b_a", "mu", "C_em", "R_e", "R_l")


def refused(capsys, argv, *words):
    """Run the command in-process: exit 2, one line on stderr holding every word, no stdout."""
    with pytest.raises(SystemExit) as exc:  # argparse's own errors exit, ours return
        raise SystemExit(main(argv))
    out, err = capsys.readouterr()
    assert exc.value.code == 2, (argv, err)
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err, err
    for word in words:
        assert word in err, (argv, err)
    assert out == ""
    return err


# -- simulate ---------------------------------------------------------------------------------

def test_the_nyquist_bound_at_small_amplitude_is_the_linear_frequency():
    """Near z = 0 the cables' stiffness is the pretension's (8 f_pt + 4 T_w) / l_o."""
    p = Parameters()
    expected = math.sqrt(p.linear_stiffness / p.m_e) / (2 * math.pi)
    assert highest_frequency(Model.FREE, p, 1e-6) == pytest.approx(expected, rel=1e-6)
    # with a damper the bound is above both uncoupled frequencies
    tmd = highest_frequency(Model.TMD, p, 1e-6)
    assert tmd >= max(expected, math.sqrt(p.k_a / p.m_a) / (2 * math.pi))


@pytest.mark.parametrize("mm", [1, 10, 30, 150])
def test_simulate_displacements_in_mm_are_refused_with_a_hint(capsys, mm):
    refused(capsys, ["simulate", "tmd", "--z0", str(mm)], "--z0", f"--z0 {mm / 1e3:g}")
    refused(capsys, ["simulate", "tmd", "--z2-0", str(mm)], "--z2-0", "mm")


@pytest.mark.parametrize("rate", [0.1, 1, 5, 9])
def test_simulate_rates_below_nyquist_are_refused(capsys, rate):
    refused(capsys, ["simulate", "tmd", "--duration", "5", "--rate", str(rate)],
            f"--rate {rate:g}", "Nyquist")


def test_a_rate_above_nyquist_is_accepted(capsys):
    assert main(["simulate", "tmd", "--duration", "5", "--rate", "20", "--json"]) == 0


@pytest.mark.parametrize("name", DAMPER_PARAMETERS)
def test_damper_parameters_for_the_free_model_are_refused(capsys, name):
    refused(capsys, ["simulate", "free", "--set", f"{name}=1"], f"--set {name}=1", "free")


@pytest.mark.parametrize("name", ["C_em", "R_e", "R_l"])
def test_coil_parameters_for_the_tmd_are_refused(capsys, name):
    refused(capsys, ["simulate", "tmd", "--set", f"{name}=1"], f"--set {name}=1")


@pytest.mark.parametrize(("argv", "words"), [
    (["free", "--z2-0", "0.01"], ["--z2-0", "no damper"]),
    (["tmd", "--friction-velocity", "1e-3"], ["--friction-velocity", "regularised"]),
    (["tmd", "--friction", "regularised", "--friction-velocity", "0"], ["--friction-velocity"]),
    (["tmd", "--duration", "1e9"], ["--duration 1e+09", "7200"]),
    (["tmd", "--duration", "7000", "--rate", "5000"], ["samples"]),
    (["tmd", "--set", "m_e=1e-9", "--duration", "1"], ["--set m_e=1e-9", "SI units"]),
    (["tmd", "--set", "k_a=1e300", "--duration", "1"], ["--set k_a=1e300", "Table 1"]),
    (["tmd", "--rate", "5"], ["--rate 5", "Nyquist", "masses"]),
])
def test_simulate_flag_refusals(capsys, argv, words):
    refused(capsys, ["simulate", *argv], *words)


def test_the_step_limit_blames_the_duration_not_the_damper(capsys):
    """A run too long to compute names the duration and rate, not the damper parameters."""
    with pytest.raises(ValueError, match="shorten the duration") as err:
        simulate(Model.FREE, duration=3e6, rate=500.0)
    assert "m_a" not in str(err.value)


# -- record -----------------------------------------------------------------------------------

@pytest.mark.parametrize(("flags", "words"), [
    (["--fault", "no_release@0"], ["--fault no_release@0"]),
    (["--band", "2"], ["--band 2"]),
    (["--release-timeout", "nan"], ["--release-timeout nan"]),
    (["--hold", "200"], ["--hold 200", "--release-timeout"]),
    (["--stop-when-settled", "5"], ["--stop-when-settled 5"]),
    (["--duration", "1e9"], ["--duration 1e+09"]),
    (["--speed", "1e-9"], ["--speed 1e-9", "at least 0.01"]),
    (["--speed", "0"], ["--speed '0'"]),
    (["--fault", "stall@-1"], ["--fault 'stall@-1'"]),
    (["--fault", "device_lost@1e9"], ["--fault device_lost@1e+09", "after the end"]),
])
def test_record_names_the_flag_not_the_setting(capsys, tmp_path, flags, words):
    err = refused(capsys, ["record", "--simulated-hardware", "--out", str(tmp_path / "r.h5"),
                           *flags], *words)
    assert "_s " not in err and "settle_band" not in err  # no internal names
    assert not (tmp_path / "r.h5").exists()


# -- import -----------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def decay():
    """A TMD decay (SI) from the model, 120 s at 500 Hz, with its tensions."""
    return simulate(Model.TMD, duration=120.0)


def write_csv(tmp_path, run, *, z_scale=1.0, t_scale=1.0, offset=0.0, **columns):
    path = tmp_path / "rec.csv"
    frame = {"time_s": run.t * t_scale, "z1_m": (run.z1 + offset) * z_scale,
             "z2_m": (run.z2 + offset) * z_scale, "tension_1_N": run.tensions[0]}
    frame.update(columns)
    pd.DataFrame(frame).to_csv(path, index=False)
    return path


def import_argv(path, tmp_path, *extra):
    return ["import", str(path), "--model", "tmd", "--out", str(tmp_path / "out.h5"), *extra]


def test_a_plausible_record_imports(capsys, tmp_path, decay):
    assert main(import_argv(write_csv(tmp_path, decay), tmp_path)) == 0


@pytest.mark.parametrize("scale", [1e3, 1e4, 1e6])
def test_displacements_not_in_metres_are_refused(capsys, tmp_path, decay, scale):
    refused(capsys, import_argv(write_csv(tmp_path, decay, z_scale=scale), tmp_path),
            "--units mm")
    assert not (tmp_path / "out.h5").exists()


def test_units_mm_imports_the_same_record(capsys, tmp_path, decay):
    assert main(import_argv(write_csv(tmp_path, decay, z_scale=1e3), tmp_path,
                            "--units", "mm")) == 0
    with open_recording(tmp_path / "out.h5") as rec:
        assert np.allclose(rec.signal("z1"), decay.z1, rtol=1e-12, atol=1e-15)


@pytest.mark.parametrize("scale", [1e3, 1e6])
def test_time_not_in_seconds_is_refused(capsys, tmp_path, decay, scale):
    refused(capsys, import_argv(write_csv(tmp_path, decay, t_scale=scale), tmp_path),
            "--time-units ms" if scale == 1e3 else "time_s")


def test_time_units_ms_imports(capsys, tmp_path, decay):
    assert main(import_argv(write_csv(tmp_path, decay, t_scale=1e3), tmp_path,
                            "--time-units", "ms")) == 0


@pytest.mark.parametrize("offset", [-0.5, 0.05, 0.1, 0.5, 1.0])
def test_a_record_not_about_the_rest_position_is_refused(capsys, tmp_path, decay, offset):
    refused(capsys, import_argv(write_csv(tmp_path, decay, offset=offset), tmp_path), "rest")


@pytest.mark.parametrize("column", ["z2_m", "tension_1_N"])
def test_an_all_zero_column_is_refused(capsys, tmp_path, decay, column):
    path = write_csv(tmp_path, decay, **{column: np.zeros(decay.t.size)})
    refused(capsys, import_argv(path, tmp_path), "constant", column.rsplit("_", 1)[0])


def test_tensions_beyond_the_load_cells_range_are_refused(capsys, tmp_path, decay):
    path = write_csv(tmp_path, decay, tension_1_N=decay.tensions[0] * 1e3)
    refused(capsys, import_argv(path, tmp_path), "tension_1", "range")


@pytest.mark.parametrize(("argv_extra", "words"), [
    (["--release-time", "nan"], ["--release-time nan"]),
    (["--release-time", "1e9"], ["--release-time 1e+09", "outside the record"]),
])
def test_release_time_refusals(capsys, tmp_path, decay, argv_extra, words):
    refused(capsys, import_argv(write_csv(tmp_path, decay), tmp_path, *argv_extra), *words)


def test_csv_messages_are_plain(capsys, tmp_path):
    path = tmp_path / "one.csv"
    path.write_text("time_s,z1_m\n0,0.03\n")
    refused(capsys, import_argv(path, tmp_path), "1 sample,")
    path.write_text("time_s,z1_m\n" + "".join(f"{i * 0.002},0.01\n" for i in range(20))
                    + "0.04,\n")
    err = refused(capsys, import_argv(path, tmp_path), "an empty cell")
    assert "np.float64" not in err


def test_tdms_channels_of_unequal_length_are_refused(capsys, tmp_path, decay):
    path = tmp_path / "r.tdms"
    props = {"wf_increment": 0.002}
    with TdmsWriter(path) as writer:
        writer.write_segment([
            ChannelObject("l", "ee", decay.z1, properties=props),
            ChannelObject("l", "damper", decay.z2[:100], properties=props),
            ChannelObject("l", "text", np.array(["a", "b"]), properties=props),
        ])
    refused(capsys, ["import", str(path), "--model", "tmd", "--map", "z1=l/ee", "--map",
                     "z2=l/damper", "--out", str(tmp_path / "o.h5")],
            f"z1 has {decay.z1.size} samples", "z2 has 100 samples")
    refused(capsys, ["import", str(path), "--model", "tmd", "--map", "z1=l/text",
                     "--out", str(tmp_path / "o.h5")], "l/text", "does not hold numbers")


def test_a_release_timeout_says_when_it_was_seen(capsys, tmp_path):
    """The timeout is checked per block of samples: the message says both times, and the
    time it was seen is the last sample saved."""
    out = tmp_path / "nr.h5"
    assert main(["record", "--simulated-hardware", "--speed", "max", "--fault", "no_release@3",
                 "--out", str(out)]) == 1
    err = capsys.readouterr().err
    seen = float(re.search(r"recorded up to ([0-9.]+) s", err).group(1))
    zero = float(re.search(r"zeroed at ([0-9.]+) s", err).group(1))
    # the timeout counts from the zero (the wait for the bench to come to rest is not counted)
    assert "no release within 3 s of the zero" in err and seen >= zero + 3.0
    with open_recording(out) as rec:
        assert rec.n_samples / rec.rate_hz == pytest.approx(seen)


# -- seeds ------------------------------------------------------------------------------------

def _commands_with_a_seed() -> list[str]:
    from app.cli.main import COMMANDS, build_parser

    found = []
    for name in COMMANDS:
        sub = build_parser([name])._subparsers._group_actions[0].choices[name]
        if any("--seed" in action.option_strings for action in sub._actions):
            found.append(name)
    return found


def test_the_commands_with_a_seed_are_the_expected_ones():
    assert _commands_with_a_seed() == ["simulate", "record", "run", "gui", "sweep", "tune"]


@pytest.mark.parametrize("command", _commands_with_a_seed())
@pytest.mark.parametrize("seed", ["-1", str(2**32), str(10**30), "1.5"])
def test_a_seed_outside_numpys_range_is_refused_by_its_option(capsys, command, seed):
    refused(capsys, [command, "--seed", seed], "--seed", seed)


@pytest.mark.parametrize("seed", [2**32 - 1])
def test_the_largest_seed_tunes(capsys, seed):
    argv = ["tune", "tmd", "--vary", "k_a", "--bounds", "k_a=4:40", "--band", "0.3", "--duration",
            "20", "--grid-points", "4", "--max-evaluations", "12", "--seed", str(seed),
            "--json"]
    assert main(argv) == 0
