"""The one reader of hand-written TOML (daq.config_file): every file it reads (bench file,
protocol, bench variability file) refuses arrays or tables nested past its bound in one line
naming the file, however deep (5000 levels exhaust the parser's stack)."""

import os
from pathlib import Path

import pytest

from app.protocol import ProtocolError, load_protocol
from daq.channels import load_channel_map
from daq.config_file import MAX_BYTES, MAX_NESTING, ConfigFileError, Table, load_toml
from daq.errors import ConfigurationError
from daq.variability import VariabilityError, load_variability

BENCH = Path(__file__).resolve().parent.parent / "daq" / "bench.toml"


def nested(depth: int) -> str:
    """``depth`` arrays and tables in all (the root table counts one)."""
    return f"a = {'[' * (depth - 1)}{']' * (depth - 1)}\n"


@pytest.mark.parametrize("depth", [MAX_NESTING + 1, 500, 5000])
def test_nesting_past_the_bound_is_one_line_naming_the_file(tmp_path, depth):
    path = tmp_path / "deep.toml"
    path.write_text(nested(depth))
    with pytest.raises(ConfigFileError) as err:
        load_toml(path)
    assert str(err.value) == (f"{path}: arrays or tables nested more than 32 deep: not a "
                              "configuration file as written by hand")


def test_nesting_up_to_the_bound_is_read(tmp_path):
    path = tmp_path / "deep.toml"
    path.write_text(nested(MAX_NESTING) + "b = { c = { d = 1 } }\n")
    assert load_toml(path)["b"] == {"c": {"d": 1}}


@pytest.mark.parametrize(("load", "error"), [(load_channel_map, ConfigurationError),
                                             (load_protocol, ProtocolError),
                                             (load_variability, VariabilityError)])
def test_every_reader_of_hand_written_toml_refuses_5000_levels(tmp_path, load, error):
    path = tmp_path / "deep.toml"
    path.write_text("x = " + "{ a = " * 5000 + "1" + " }" * 5000 + "\n" + BENCH.read_text())
    with pytest.raises(error) as err:
        load(path)
    assert str(err.value).startswith(f"{path}") and "nested more than 32 deep" in str(err.value)


def test_a_named_pipe_is_refused_without_waiting_for_a_writer(tmp_path):
    pipe = tmp_path / "bench.toml"
    os.mkfifo(pipe)
    with pytest.raises(ConfigFileError) as err:
        load_toml(pipe)
    assert str(err.value) == f"{pipe}: not a regular file (a named pipe): name a TOML file"


def test_a_link_to_a_device_is_refused_before_reading_it(tmp_path):
    link = tmp_path / "bench.toml"
    link.symlink_to("/dev/zero")  # read whole, it would exhaust the memory
    with pytest.raises(ConfigFileError) as err:
        load_toml(link)
    assert str(err.value) == f"{link}: not a regular file (a character device): name a TOML file"


def test_a_link_to_a_regular_file_is_read(tmp_path):
    link = tmp_path / "bench.toml"
    link.symlink_to(BENCH)
    assert load_toml(link)["bench"]["rate_hz"] == 500


def test_a_file_over_the_size_cap_is_refused_and_one_at_it_read(tmp_path):
    path = tmp_path / "big.toml"
    path.write_text("a = 1\n" + "#" * (MAX_BYTES - 7) + "\n")
    assert path.stat().st_size == MAX_BYTES and load_toml(path) == {"a": 1}
    path.write_text("a = 1\n" + "#" * (MAX_BYTES - 6) + "\n")
    with pytest.raises(ConfigFileError) as err:
        load_toml(path)
    assert str(err.value) == (f"{path}: {MAX_BYTES + 1} bytes, more than the 1 MB a "
                              "configuration file may hold")


@pytest.mark.parametrize(("value", "words"), [
    ("1" + "0" * 308, None), ("2" + "0" * 308, "309-digit integer, too large"),
    ("0x" + "f" * 400, "482-digit integer, too large"),
    ("0x" + "f" * 5000, "6021-digit integer, too large")])  # beyond 4300 digits as text
def test_an_integer_beyond_a_float_is_refused_naming_its_key(tmp_path, value, words):
    path = tmp_path / "n.toml"
    path.write_text(f"[t]\nx = {value}\nn = {value}\n")
    table = Table(path, "", load_toml(path)).table("t")
    if words is None:
        assert table.number("x") == 1e308 and table.integer("n") == 10 ** 308
        return
    for read in (table.number, table.integer):
        with pytest.raises(ConfigFileError) as err:
            read("x")
        assert str(err.value) == f"{path}: key 't.x': {words}"


def test_an_integer_longer_than_python_reads_is_one_line_naming_its_line(tmp_path):
    path = tmp_path / "n.toml"
    path.write_text("a = 1\n# " + "9" * 5000 + "\nb = 1" + "0" * 4300 + "\n")
    with pytest.raises(ConfigFileError) as err:
        load_toml(path)
    assert str(err.value) == f"{path}: line 3: an integer of more than 4300 digits, too large"


@pytest.mark.parametrize("text", ["a\x00b", "two\nlines", "tab\there", "bell\x07"])
def test_a_string_with_a_control_character_is_refused(tmp_path, text):
    table = Table("f.toml", "t", {"s": text})
    with pytest.raises(ConfigFileError, match=r"key 't.s': holds the control character U\+"):
        table.string("s")
