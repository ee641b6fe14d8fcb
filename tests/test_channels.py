"""The bench's channel map file and every way a map file can be wrong."""

import textwrap

import pytest

from daq.channels import ChannelKind, load_channel_map
from daq.errors import ConfigurationError

GOOD_LASER = """
[[channels]]
name = "z1"
kind = "laser"
physical_channel = "Dev1/ai0"
units = "m"
min = -0.1
max = 0.1
resolution = 2e-6
scale = { slope_m_per_v = 0.02 }
"""


def write(tmp_path, text):
    path = tmp_path / "bench.toml"
    path.write_text(textwrap.dedent(text))
    return path


def test_repository_bench_map():
    m = load_channel_map()
    assert m.rate_hz == 500.0
    assert m.names == ("z1", "z2", "tension_1", "tension_2", "tension_3", "tension_4")
    assert m["z1"].kind is ChannelKind.LASER and m["z1"].units == "m" and m["z1"].zero
    assert m["z1"].resolution == pytest.approx(2e-6)
    assert m["z1"].scale.slope == pytest.approx(0.03)
    cell = m["tension_3"]
    assert cell.kind is ChannelKind.LOAD_CELL and cell.units == "N" and not cell.zero
    assert cell.bridge.rated_force_n == 30.0 and cell.physical_channel == "PXI1Slot2/ai2"
    assert {c.device for c in m.channels} == {"PXI1Slot2", "PXI1Slot3"}
    assert m.without("z2").names == ("z1", "tension_1", "tension_2", "tension_3", "tension_4")


def test_minimal_map(tmp_path):
    m = load_channel_map(write(tmp_path, '[bench]\nname = "b"\nrate_hz = 100\n' + GOOD_LASER))
    assert m.names == ("z1",) and m.rate_hz == 100.0 and m["z1"].scale.offset == 0.0


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (("rate_hz = 100", "rate_hz = -1"), "'bench.rate_hz': -1 Hz is outside 50 Hz to 25.6 kHz"),
        (("rate_hz = 100", 'rate_hz = "fast"'), "'bench.rate_hz': expected a number"),
        (('name = "b"', 'name = "b"\ncolour = 3'), "unknown key 'bench.colour'"),
        (("min = -0.1", "min = 0.5"), "max (0.1) must be greater than min (0.5)"),
        (('units = "m"', 'units = "mm"'), "'channels[0].units': 'mm' is not one of m"),
        (('kind = "laser"', 'kind = "load_cell"'), "must be of kind 'laser'"),
        (('name = "z1"', 'name = "z9"'), "'channels[0].name': 'z9' is not one of"),
        (('"Dev1/ai0"', '"ai0"'), "is not like 'PXI1Slot2/ai0'"),
        (("resolution = 2e-6\n", ""), "missing key 'channels[0].resolution'"),
        (("slope_m_per_v = 0.02", "slope_m_per_v = 0"), "'channels[0].scale.slope_m_per_v'"),
        (("max = 0.1", "max = 0.1\ngain = 2"), "unknown key 'channels[0].gain'"),
        (("max = 0.1", "max = ["), "TOML syntax error"),
        (('name = "z1"', 'name = "z2"'), "the z1 laser channel is required"),
    ],
)
def test_bad_maps_name_file_and_key(tmp_path, change, message):
    text = '[bench]\nname = "b"\nrate_hz = 100\n' + GOOD_LASER
    old, new = change
    assert old in text
    path = write(tmp_path, text.replace(old, new, 1))
    with pytest.raises(ConfigurationError) as err:
        load_channel_map(path)
    assert message in str(err.value)
    assert str(path) in str(err.value) or "z1 laser channel" in message


def test_duplicate_channel(tmp_path):
    path = write(tmp_path, '[bench]\nname = "b"\nrate_hz = 100\n' + GOOD_LASER + GOOD_LASER)
    with pytest.raises(ConfigurationError, match="duplicate"):
        load_channel_map(path)


def test_missing_file(tmp_path):
    with pytest.raises(ConfigurationError, match="no such file"):
        load_channel_map(tmp_path / "nope.toml")
