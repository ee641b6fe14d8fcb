"""The one reader of hand-written TOML (daq.config_file): every file it reads (bench file,
protocol, bench variability file) refuses arrays or tables nested past its bound in one line
naming the file, however deep (5000 levels exhaust the parser's stack)."""

from pathlib import Path

import pytest

from app.protocol import ProtocolError, load_protocol
from daq.channels import load_channel_map
from daq.config_file import MAX_NESTING, ConfigFileError, load_toml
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
