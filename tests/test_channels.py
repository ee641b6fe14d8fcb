"""The bench's channel map file and every way a map file can be wrong."""

import re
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
        (("rate_hz = 100", "rate_hz = -1"), "'bench.rate_hz': -1 Hz is outside 100 Hz to 25.6 kHz"),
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


def _map_with(tmp_path, old, new):
    text = '[bench]\nname = "b"\nrate_hz = 100\n' + GOOD_LASER
    assert old in text
    return write(tmp_path, text.replace(old, new, 1))


@pytest.mark.parametrize(("rate", "accepted"), [
    ("100", True), ("25600", True), ("25_600.0", True), ("99.99", False), ("50", False),
    ("25600.5", False),
    ("0.4", False), ("1e7", False), ("1e308", False), ("5e-324", False)])
def test_the_rate_lies_between_100_hz_and_25_6_khz(tmp_path, rate, accepted):
    path = _map_with(tmp_path, "rate_hz = 100", f"rate_hz = {rate}")
    if accepted:
        assert load_channel_map(path).rate_hz == float(rate.replace("_", ""))
        return
    with pytest.raises(ConfigurationError) as err:
        load_channel_map(path)
    assert str(err.value).startswith(f"{path}: key 'bench.rate_hz': ")
    assert "Hz is outside 100 Hz to 25.6 kHz (the bench records at 500 Hz" in str(err.value)


@pytest.mark.parametrize(("old", "new", "words"), [
    ("resolution = 2e-6", "resolution = 2e-4", None),
    ("resolution = 2e-6", "resolution = 2.1e-4", "'channels[0].resolution': 0.00021 is above the "
     "maximum 0.0002"),
    ("resolution = 2e-6", "resolution = 1e-10", "'channels[0].resolution': 1e-10 is below"),
    ("min = -0.1", "min = -1.5", "'channels[0].min': -1.5 is below the minimum -1"),
    ("slope_m_per_v = 0.02", "slope_m_per_v = -1.0", None),
    ("slope_m_per_v = 0.02", "slope_m_per_v = -1.5", "-1.5 must be 1e-06 to 1 m/V"),
    ("slope_m_per_v = 0.02", "slope_m_per_v = 1e-7", "1e-07 must be 1e-06 to 1 m/V"),
    ("slope_m_per_v = 0.02", "slope_m_per_v = 0.02, offset_m = 2.0",
     "'channels[0].scale.offset_m': 2 is above the maximum 1"),
    ('name = "b"', 'name = "b"\nmax_calibration_age_days = 0.5',
     "'bench.max_calibration_age_days': 0.5 is below the minimum 1"),
])
def test_every_number_of_a_channel_is_bounded(tmp_path, old, new, words):
    path = _map_with(tmp_path, old, new)
    if words is None:
        load_channel_map(path)
        return
    with pytest.raises(ConfigurationError) as err:
        load_channel_map(path)
    assert words in str(err.value) and str(path) in str(err.value)


@pytest.mark.parametrize(("physical", "accepted"), [
    ("Dev1/ai0", True), ("PXI1Slot3/ai15", True), ("pxi1slot3/AI1", True),
    ("cDAQ1Mod_2/ai7", True), ("Dev1/ai0:1", False), ("Dev1/ai0,Dev1/ai1", False),
    ("/", False), ("Dev1/", False), ("/ai0", False), ("Dev1/ao0", False), ("Dev1/ai0 ", False),
    ("Dev1/ai0/x", False), ("Dev1/a\u01300", False), ("Dev1/ai999", True), ("Dev1/ai1000", False),
    ("D" * 64 + "/ai0", True), ("D" * 65 + "/ai0", False)])
def test_a_physical_channel_is_one_analog_input(tmp_path, physical, accepted):
    path = _map_with(tmp_path, '"Dev1/ai0"', f'"{physical}"')
    if accepted:
        assert load_channel_map(path)["z1"].physical_channel == physical
        return
    with pytest.raises(ConfigurationError, match="is not like 'PXI1Slot2/ai0': one analog input"):
        load_channel_map(path)


@pytest.mark.parametrize(("serial", "accepted"), [
    ("0x1F0A2B3", True), ("1f0a2b3", True), ("0X1F", False), ("-0x1", False), ("1_0", False),
    ("+1", False), ("0x", False), (" 1F", False)])
def test_a_device_serial_is_hexadecimal_digits(tmp_path, serial, accepted):
    path = _map_with(tmp_path, "[[channels]]", f'[devices.Dev1]\nserial = "{serial}"\n\n'
                     "[[channels]]")
    if accepted:
        assert load_channel_map(path).devices["Dev1"].serial == serial
        return
    with pytest.raises(ConfigurationError, match=f"serial: '{re.escape(serial)}' is not hex"):
        load_channel_map(path)


@pytest.mark.parametrize(("name", "accepted"), [("b", True), ("x" * 200, True), ("", False),
                                                ("  ", False), ("x" * 201, False)])
def test_the_bench_is_named_in_1_to_200_characters(tmp_path, name, accepted):
    path = _map_with(tmp_path, 'name = "b"', f'name = "{name}"')
    if accepted:
        assert load_channel_map(path).name == name
        return
    with pytest.raises(ConfigurationError, match=r"'bench.name': .* name the bench in 1 to 200"):
        load_channel_map(path)
