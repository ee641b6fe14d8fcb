"""Every validation path of the parameter set."""

import dataclasses
import math

import pytest

from analysis import ParameterError, Parameters
from analysis.parameters import NON_NEGATIVE, POSITIVE

TABLE_1 = {
    "m_e": 0.5225, "b_f": 0.0031, "k_c": 25000.0, "b_c": 90.0, "T_w": 3.4, "l_o": 1.06,
    "f_pt": 10.0, "m_a": 0.067, "k_a": 12.0, "b_a": 0.4, "mu": 0.1, "C_em": 2.65,
    "R_e": 85.15, "R_l": 20.0,
}
FIELDS = {f.name: f for f in dataclasses.fields(Parameters)}


def test_defaults_are_table_1():
    values = Parameters().as_dict()
    assert {k: values[k] for k in TABLE_1} == TABLE_1
    assert values["g"] == pytest.approx(9.81)


def test_names_are_the_documented_ones():
    assert set(Parameters.names()) == set(TABLE_1) | {"g"}


def test_every_parameter_has_a_unit_and_description():
    for name in Parameters.names():
        assert Parameters.unit(name)
        assert Parameters.description(name)


def test_replace_returns_a_new_validated_copy():
    p = Parameters()
    q = p.replace(k_c=20_000, mu=0)
    assert (q.k_c, q.mu, p.k_c) == (20_000.0, 0.0, 25_000.0)
    assert isinstance(q.k_c, float)


def test_unknown_name_is_refused_and_named():
    with pytest.raises(ParameterError, match="unknown parameter 'k_x'"):
        Parameters().replace(k_x=1.0)


@pytest.mark.parametrize("value", [math.nan, math.inf, -math.inf])
@pytest.mark.parametrize("name", sorted(FIELDS))
def test_non_finite_values_are_refused(name, value):
    with pytest.raises(ParameterError, match=f"'{name}'.*finite"):
        Parameters().replace(**{name: value})


@pytest.mark.parametrize(
    "name", sorted(n for n, f in FIELDS.items() if f.metadata["limit"] is POSITIVE)
)
def test_positive_parameters_refuse_zero_and_negative(name):
    for bad in (0.0, -1.0):
        with pytest.raises(ParameterError, match=rf"'{name}' = {bad}.*> 0"):
            Parameters().replace(**{name: bad})


@pytest.mark.parametrize(
    "name", sorted(n for n, f in FIELDS.items() if f.metadata["limit"] is NON_NEGATIVE)
)
def test_non_negative_parameters_accept_zero_refuse_negative(name):
    assert getattr(Parameters().replace(**{name: 0.0}), name) == 0.0
    with pytest.raises(ParameterError, match=rf"'{name}' = -0.5.*>= 0"):
        Parameters().replace(**{name: -0.5})


def test_the_physically_required_limits():
    positive = {n for n, f in FIELDS.items() if f.metadata["limit"] is POSITIVE}
    # masses, lengths, stiffnesses, the coil resistance and g must be > 0
    assert {"m_e", "m_a", "l_o", "k_c", "k_a", "R_e", "g"} <= positive
    # a shorted load (R_l = 0), frictionless damper, no coupling are legitimate
    assert {"R_l", "mu", "C_em", "b_a", "b_c", "b_f", "f_pt", "T_w"}.isdisjoint(positive)


@pytest.mark.parametrize("value", ["12", None, True, [1.0]])
def test_non_numbers_are_refused(value):
    with pytest.raises(ParameterError, match="'k_a' must be a number"):
        Parameters().replace(k_a=value)


def test_assignments_from_a_command_line():
    p = Parameters().with_assignments(["k_a=10", " mu = 0.2", "R_l=1e3"])
    assert (p.k_a, p.mu, p.R_l) == (10.0, 0.2, 1000.0)


@pytest.mark.parametrize(
    ("text", "message"),
    [("k_a", "expected NAME=VALUE"), ("=3", "expected NAME=VALUE"),
     ("k_a=ten", "'k_a': 'ten' is not a number"), ("zz=1", "unknown parameter 'zz'"),
     ("m_e=-2", "'m_e' = -2.0 is out of range")],
)
def test_bad_assignments(text, message):
    with pytest.raises(ParameterError, match=message):
        Parameters().with_assignments([text])


def test_from_mapping_and_frozen():
    p = Parameters.from_mapping({"m_a": 0.1})
    assert p.m_a == 0.1
    with pytest.raises(dataclasses.FrozenInstanceError):
        p.m_a = 0.2  # type: ignore[misc]


def test_derived_quantities_by_hand():
    p = Parameters()
    assert p.electrical_damping == pytest.approx(2.65**2 / (85.15 + 20.0))
    assert p.friction_force == pytest.approx(0.1 * 0.067 * 9.81)
    assert p.linear_stiffness == pytest.approx((8 * 10 + 4 * 3.4) / 1.06)
