"""Protocol files: the shipped ones load, and every kind of mistake is one clear message."""

import os
import re
from pathlib import Path

import pytest

from analysis import Model
from app.cli.main import main
from app.protocol import ProtocolError, load_protocol
from app.report import write_report
from app.runner import ProtocolResult, RunSummary
from daq.adjustment import Adjustment

ROOT = Path(__file__).parent.parent
DAMPER_PARAMETERS = ("m_a", "k_a", "b_a", "mu", "C_em", "R_e", "R_l")
PROTOCOLS = sorted((Path(__file__).parent.parent / "protocols").glob("*.toml"))
BASE = """\
[protocol]
name = "t"
model = "tmd"
repetitions = 2

[parameters]
k_a = 10.0

[adjustable]
k_a = { min = 5.0, max = 20.0 }

[release]
displacement_m = 0.03

[sensors]
required = ["z1", "z2"]

[acceptance]
simulated_tolerance = 0.1
"""


def write(tmp_path, text):
    path = tmp_path / "p.toml"
    path.write_text(text)
    return path


def test_the_paper_protocols_and_variants_load():
    names = {p.stem for p in PROTOCOLS}
    assert {"free", "tmd", "etmd", "free_10mm", "free_20mm"} <= names
    assert len([n for n in names if n.startswith("etmd_R_l_")]) >= 3
    for path in PROTOCOLS:
        p = load_protocol(path)
        assert p.repetitions == 3 and p.release.max_duration_s == 1200.0
        assert p.acceptance.describe()
    tmd = load_protocol(Path(__file__).parent.parent / "protocols/tmd.toml")
    assert tmd.model is Model.TMD and tmd.parameters.m_a == 0.067 and tmd.parameters.k_a == 12
    assert load_protocol(Path(__file__).parent.parent / "protocols/free_10mm.toml"
                         ).release.displacement_m == 0.01


def test_base_protocol(tmp_path):
    p = load_protocol(write(tmp_path, BASE))
    assert (p.name, p.model, p.repetitions, p.parameters.k_a) == ("t", Model.TMD, 2, 10.0)
    assert p.release.band == 0.05 and p.required_sensors == ("z1", "z2")
    assert len(p.sha256) == 64 and p.text == BASE


@pytest.mark.parametrize(
    ("old", "new", "message"),
    [
        ('model = "tmd"', 'model = "tmd"\ncolour = "red"', "unknown key 'protocol.colour'"),
        ('model = "tmd"', 'model = "tdm"', "'protocol.model': 'tdm' is not one of free, tmd, etmd"),
        ("repetitions = 2", 'repetitions = "two"', "'protocol.repetitions': expected an integer"),
        ("repetitions = 2", "repetitions = 0", "'protocol.repetitions': 0 is below the minimum 1"),
        ("k_a = 10.0\n", "k_a = -3.0\n", "'k_a' = -3.0 is out of range"),
        ("k_a = 10.0\n", "k_b = 1.0\n", "unknown parameter 'parameters.k_b'"),
        ("displacement_m = 0.03", "displacement_m = 0.5", "above the maximum 0.15"),
        ("displacement_m = 0.03", "", "missing key 'release.displacement_m'"),
        ('["z1", "z2"]', '["z1", "z7"]', "unknown channel 'z7'"),
        ('["z1", "z2"]', '["z2"]', "z1 is always required"),
        ("simulated_tolerance = 0.1", "", "set at least one of"),
        ("simulated_tolerance = 0.1", "min_reduction = 0.1", "go together"),
        ("{ min = 5.0, max = 20.0 }", "{ min = 11.0, max = 20.0 }", "outside [11, 20]"),
        ('name = "t"', 'name = "a b"', "must be letters, digits"),
        ("[release]", "[release", "TOML syntax error"),
        ('name = "t"\n', "", "missing key 'protocol.name'"),
    ],
)
def test_bad_protocols(tmp_path, old, new, message):
    assert old in BASE
    path = write(tmp_path, BASE.replace(old, new, 1))
    with pytest.raises(ProtocolError) as err:
        load_protocol(path)
    assert message in str(err.value)
    assert str(path) in str(err.value)


def test_free_model_cannot_require_the_damper_laser(tmp_path):
    free = BASE.replace('model = "tmd"', 'model = "free"').replace("k_a = 10.0", "")
    path = write(tmp_path, free.replace("k_a = { min = 5.0, max = 20.0 }", ""))
    with pytest.raises(ProtocolError, match="z2 needs a damper"):
        load_protocol(path)


def test_adjustments_within_limits_only(tmp_path):
    p = load_protocol(write(tmp_path, BASE))
    assert p.with_adjustments(["k_a=15"]).parameters.k_a == 15.0
    with pytest.raises(ProtocolError, match="outside the protocol's limits"):
        p.with_adjustments(["k_a=30"])
    with pytest.raises(ProtocolError, match="'mu' is not adjustable"):
        p.with_adjustments(["mu=0.2"])


def test_a_protocol_knows_its_changes_and_names_the_values_used(tmp_path):
    p = load_protocol(write(tmp_path, BASE.replace('name = "t"', 'name = "t"\ntitle = "soft"')))
    assert p.changes == () and p.heading == "soft (k_a = 10 N/m)"
    soft = p.with_adjustments(["k_a=15"])
    assert soft.changes == (Adjustment("k_a", 10.0, 15.0, "N/m"),)
    assert soft.heading == "soft (k_a = 15 N/m (protocol: 10 N/m))"
    assert soft.title == "soft" and soft.sha256 == p.sha256  # the file's, with its changes
    again = soft.with_adjustments(["k_a=12"])  # changed twice: still against the file's value
    assert again.changes == (Adjustment("k_a", 10.0, 12.0, "N/m"),)
    assert soft.with_adjustments(["k_a=10"]).changes == ()  # back to the file's: no change
    assert p.with_adjustments(["k_a=10"]).heading == "soft (k_a = 10 N/m)"


def test_the_heading_lists_the_adjustable_parameters_in_one_order():
    tmd = load_protocol(Path(__file__).parent.parent / "protocols/tmd.toml")
    assert tmd.heading == "TMD, Table 1 (m_a = 0.067 kg, k_a = 12 N/m)"
    both = tmd.with_adjustments(["k_a=20", "m_a=0.1"])
    assert both.heading == ("TMD, Table 1 (m_a = 0.1 kg (protocol: 0.067 kg), "
                            "k_a = 20 N/m (protocol: 12 N/m))")
    assert [c.name for c in both.changes] == ["m_a", "k_a"]
    etmd = load_protocol(Path(__file__).parent.parent / "protocols/etmd_R_l_5.toml")
    assert etmd.heading == "ETMD, load-resistance series (C_em = 2.65 V s/m, R_l = 5 ohm)"


def test_a_protocol_without_adjustable_parameters_is_headed_by_its_title(tmp_path):
    fixed = BASE.replace("[adjustable]\nk_a = { min = 5.0, max = 20.0 }\n", "")
    p = load_protocol(write(tmp_path, fixed.replace('name = "t"', 'name = "t"\ntitle = "x"')))
    assert p.adjustable == () and p.heading == "x"


@pytest.mark.parametrize("title", ["TMD (k_a = 10 N/m)", "k_a: 10", "soft k_a 9", "k_a=.5"])
def test_a_title_giving_an_adjustable_parameter_a_value_is_refused(tmp_path, title):
    path = write(tmp_path, BASE.replace('name = "t"', f'name = "t"\ntitle = "{title}"'))
    with pytest.raises(ProtocolError) as err:
        load_protocol(path)
    message = str(err.value)
    assert message.startswith(f"{path}: key 'protocol.title': gives the adjustable parameter "
                              "k_a a value")


@pytest.mark.parametrize("title", ["TMD with a softer k_a", "mu = 0.1 (fixed)", "m_a = 0.067",
                                   "a k_a_2 spring"])
def test_a_title_may_name_an_adjustable_parameter_or_give_a_fixed_one_a_value(tmp_path, title):
    path = write(tmp_path, BASE.replace('name = "t"', f'name = "t"\ntitle = "{title}"'))
    assert load_protocol(path).title == title


def test_protocols_are_data(tmp_path):
    """Nothing in a protocol is executed: a string that looks like code stays a string."""
    path = write(tmp_path, BASE.replace('name = "t"', 'name = "t"\ntitle = "__import__(\'os\')"'))
    assert load_protocol(path).title == "__import__('os')"


# -- protocols that could never pass or never finish --------------------------------------

@pytest.mark.parametrize(("old", "new", "words"), [
    ("displacement_m = 0.03", "displacement_m = 0.03\nmax_duration_s = 20",
     ["settle_margin_s = 30", "max_duration_s = 20"]),
    ("displacement_m = 0.03", "displacement_m = 0.03\nhold_s = 200",
     ["hold_s", "release_timeout"]),
    ("displacement_m = 0.03", "displacement_m = 0.03\nrelease_timeout_s = 1e6",
     ["release_timeout_s"]),
    ("{ min = 5.0, max = 20.0 }", "{ min = 40.0, max = 4.0 }", ["min 40 is greater than max 4"]),
    ("repetitions = 2", "repetitions = 1000000000", ["repetitions", "maximum 100"]),
    ('name = "t"', f'name = "{"n" * 5000}"', ["5000 characters"]),
    ('name = "t"', 'name = "settling_times"', ["a file of every report"]),
    ('name = "t"', 'name = "Settling_Times"', ["a file of every report"]),
    ('name = "t"', 'name = "t"\ntitle = "x\\n# injected\\n| a | b |"', ["title", "one line"]),
    ("k_a = 10.0\n\n[adjustable]\nk_a = { min = 5.0, max = 20.0 }",
     "k_a = 1e300\n\n[adjustable]\nk_a = { min = 5.0, max = 1e301 }",
     ["[parameters]", "cannot be simulated", "e+"]),
    ("max = 20.0", "max = 1e300", ["'adjustable.k_a' = 1e+300", "cannot be simulated"]),
])
def test_protocols_that_can_never_pass_are_refused(tmp_path, old, new, words):
    assert old in BASE
    path = write(tmp_path, BASE.replace(old, new, 1))
    with pytest.raises(ProtocolError) as err:
        load_protocol(path)
    message = str(err.value)
    assert str(path) in message and "\n" not in message
    for word in words:
        assert word in message, message
    assert not re.search(r"\d{20}", message)  # numbers as %g, never 150 digits


@pytest.mark.parametrize("name", DAMPER_PARAMETERS)
def test_a_free_protocol_refuses_damper_parameters(tmp_path, name):
    text = BASE.replace('model = "tmd"', 'model = "free"').replace("k_a = 10.0", f"{name} = 1")
    text = text.replace('required = ["z1", "z2"]', 'required = ["z1"]')
    path = write(tmp_path, text.replace("k_a = { min = 5.0, max = 20.0 }", ""))
    with pytest.raises(ProtocolError, match=f"'parameters.{name}': the free model does not"):
        load_protocol(path)


def test_a_byte_order_mark_is_accepted(tmp_path):
    path = tmp_path / "bom.toml"
    path.write_text(BASE, encoding="utf-8-sig")
    assert path.read_bytes()[:3] == b"\xef\xbb\xbf"
    assert load_protocol(path).name == "t"


def test_an_adjustment_that_cannot_be_simulated(tmp_path):
    wide = BASE.replace("max = 20.0", "max = 1e300")
    with pytest.raises(ProtocolError):  # refused at load already; a narrower check below
        load_protocol(write(tmp_path, wide))
    p = load_protocol(write(tmp_path, BASE))
    with pytest.raises(ProtocolError, match="outside the protocol's limits"):
        p.with_adjustments(["k_a=1e300"])


def test_run_of_an_unsimulable_protocol_leaves_no_folder(capsys, tmp_path):
    path = write(tmp_path, BASE.replace("k_a = 10.0", "k_a = 1e300")
                 .replace("max = 20.0", "max = 1e301"))
    assert main(["run", str(path), "--simulated-hardware", "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "cannot be simulated" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "o").exists()


def test_a_title_cannot_inject_markdown_into_the_report(tmp_path):
    title = "a | b ## c"
    p = load_protocol(write(tmp_path, BASE.replace('name = "t"', f'name = "t"\ntitle = "{title}"')))
    out = tmp_path / "out"
    out.mkdir()
    summary = RunSummary((ProtocolResult(p, None, ()),), "s", "f", aborted=True)
    text = write_report(summary, out).read_text()
    headings = [line for line in text.splitlines() if line.startswith("#")]
    assert headings == ["# Release tests", "## Settling times (s)",
                        "## t: a \\| b ## c (k_a = 10 N/m)"]
    assert "| Test 1 |" not in text and "2 repetitions not run" in text


# -- the pre-run checklist's pretension tolerance ------------------------------------------------


def test_the_pretension_tolerance_defaults_to_2_5_percent_and_is_set_by_the_protocol(tmp_path):
    from app.protocol import PRETENSION_TOLERANCE

    assert PRETENSION_TOLERANCE == 0.025
    assert load_protocol(ROOT / "protocols/tmd.toml").pretension_tolerance == 0.025
    text = (ROOT / "protocols/tmd.toml").read_text() + "\n[pretension]\ntolerance = 0.05\n"
    assert load_protocol(write(tmp_path, text)).pretension_tolerance == 0.05


@pytest.mark.parametrize(("table", "words"), [
    ("tolerance = 0.5\n", "'pretension.tolerance': 0.5 is above the maximum 0.2"),  # N meant?
    ("tolerance = 0.001\n", "'pretension.tolerance': 0.001 is below the minimum 0.005"),
    ("tolerance = 'x'\n", "'pretension.tolerance': expected a number"),
    ("tolerance_n = 0.5\n", "tolerance_n"),
])
def test_a_pretension_tolerance_beyond_its_bounds_is_refused(tmp_path, table, words):
    text = (ROOT / "protocols/tmd.toml").read_text() + "\n[pretension]\n" + table
    with pytest.raises(ProtocolError) as err:
        load_protocol(write(tmp_path, text))
    assert words in str(err.value)


@pytest.mark.parametrize("name", ["CON", "con", "Prn", "aux", "NUL", "COM1", "com9", "LPT1",
                                  "lpt9"])
def test_a_windows_device_name_is_refused_as_a_protocol_name(tmp_path, name):
    """Recordings and report files are named after the protocol: Windows can create none of
    them under a device name, in any case."""
    path = write(tmp_path, BASE.replace('name = "t"', f'name = "{name}"'))
    with pytest.raises(ProtocolError) as err:
        load_protocol(path)
    message = str(err.value)
    assert f"key 'protocol.name': {name!r} is a device name on Windows" in message
    assert str(path) in message and "\n" not in message


@pytest.mark.parametrize("name", ["CONX", "con_1", "COM10", "LPT", "nul-test", "auxiliary"])
def test_a_name_that_only_begins_like_a_windows_device_is_accepted(tmp_path, name):
    assert load_protocol(write(tmp_path, BASE.replace('name = "t"', f'name = "{name}"'))
                         ).name == name


def test_a_protocol_named_con_is_one_line_of_run_and_writes_nothing(tmp_path, capsys):
    path = write(tmp_path, BASE.replace('name = "t"', 'name = "CON"'))
    out = tmp_path / "out"
    assert main(["run", str(path), "--simulated-hardware", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "is a device name on Windows" in err
    assert not out.exists()


@pytest.mark.parametrize("deep", ["[" * 5000 + "]" * 5000, "{ a = " * 5000 + "1" + " }" * 5000,
                                  "[" * 33 + "]" * 33], ids=["5000 arrays", "5000 tables",
                                                             "33 arrays"])
def test_a_protocol_nested_too_deep_is_one_line_of_run_and_writes_nothing(tmp_path, capsys,
                                                                          deep):
    path = write(tmp_path, f"deep = {deep}\n{BASE}")
    out = tmp_path / "out"
    assert main(["run", str(path), "--simulated-hardware", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err, err
    assert str(path) in err and "nested more than 32 deep" in err, err
    assert not out.exists()


@pytest.mark.parametrize(("old", "new", "words"), [
    ("repetitions = 2", "repetitions = 1" + "0" * 400,
     "key 'protocol.repetitions': 401-digit integer, too large"),
    ("k_a = 10.0", "k_a = 1" + "0" * 400, "key 'parameters.k_a': 401-digit integer, too large"),
    ("displacement_m = 0.03", "displacement_m = 3" + "0" * 400,
     "key 'release.displacement_m': 401-digit integer, too large"),
    ("max = 20.0", "max = 0x" + "f" * 400, "482-digit integer, too large"),
    ("repetitions = 2", "repetitions = 1" + "0" * 5000,
     "line 4: an integer of more than 4300 digits, too large"),
    ('name = "t"', 'name = "t\\u0000"', "key 'protocol.name': holds the control character U+0000"),
], ids=["repetitions", "parameter", "displacement", "hex limit", "5000 digits", "nul"])
def test_a_huge_integer_or_a_control_character_is_one_line_of_run(tmp_path, capsys, old, new,
                                                                   words):
    assert old in BASE
    path = write(tmp_path, BASE.replace(old, new, 1))
    out = tmp_path / "out"
    assert main(["run", str(path), "--simulated-hardware", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err, err
    assert str(path) in err and words in err, err
    assert not out.exists()


def test_a_named_pipe_as_protocol_is_refused_without_waiting(tmp_path, capsys):
    pipe = tmp_path / "p.toml"
    os.mkfifo(pipe)  # opening it would wait for a writer forever
    assert main(["run", str(pipe), "--simulated-hardware", "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and f"{pipe}: not a regular file (a named pipe)" in err, err
