"""Parameters: validation with clear messages, TOML round trips (property-based)."""

import dataclasses
import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ehopt import InputError, PlantParams
from ehopt.controllers import CorrectedGains, PIDGains, RBFSMESOGains
from ehopt.controllers.rbf import RBFLayout
from ehopt.records import describe_range, toml_dumps
from ehopt.scenarios import Scenario

RECORDS = [PlantParams, PIDGains, RBFSMESOGains, CorrectedGains, RBFLayout, Scenario]


def test_defaults_validate_and_carry_units_and_justifications():
    for cls in RECORDS:
        rec = cls()
        for f in cls.quantity_fields():
            assert f.metadata["unit"], f"{cls.__name__}.{f.name} has no unit"
            assert f.metadata["why"], f"{cls.__name__}.{f.name} has no justification"
        assert len(rec.to_vector()) == len(cls.names())


def test_table_1_values():
    p = PlantParams()
    assert (p.area, p.volume_1, p.mass, p.viscous_damping, p.density) == (
        0.01,
        0.00124,
        2000.0,
        95.0,
        850.0,
    )


@pytest.mark.parametrize(
    "field,value,needle",
    [
        ("mass", 0.0, "plant.mass: got 0.0, expected a finite number > 0 kg"),
        ("mass", -3.0, "plant.mass"),
        ("mass", math.nan, "nan"),
        ("bulk_modulus", math.inf, "plant.bulk_modulus: got inf"),
        ("leakage", -1e-12, "m^3/(s Pa)"),
        ("discharge_coefficient", 1.5, "in (0, 1]"),
        ("area", "0.01", "plant.area: got '0.01'"),
        ("area", True, "plant.area: got True"),
    ],
)
def test_bad_values_are_rejected_with_field_value_and_range(field, value, needle):
    with pytest.raises(InputError) as err:
        PlantParams(**{field: value})
    assert needle in str(err.value)
    assert "\n" not in str(err.value)


def test_supply_must_exceed_return_pressure():
    with pytest.raises(
        InputError,
        match="plant.supply_pressure: got 1000000.0, expected a pressure above return_pressure",
    ):
        PlantParams(supply_pressure=1e6, return_pressure=2e6)
    with pytest.raises(InputError):
        PlantParams(supply_pressure=1e6, return_pressure=1e6)


def test_unknown_key_lists_valid_keys(tmp_path):
    path = tmp_path / "p.toml"
    path.write_text("[plant]\nmas = 3.0\n")
    with pytest.raises(
        InputError,
        match=r"plant.mas: got 3.0, expected no such key \(did you mean 'mass'\?\); valid keys: "
        r"area, volume_1",
    ):
        PlantParams.from_toml(path)


def test_malformed_and_missing_files(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[plant\nmass = 1")
    with pytest.raises(InputError, match="valid TOML"):
        PlantParams.from_toml(bad)
    with pytest.raises(InputError, match="readable TOML file"):
        PlantParams.from_toml(tmp_path / "missing.toml")
    binary = tmp_path / "bin.toml"
    binary.write_bytes(b"\xff\xfe\x00")
    with pytest.raises(InputError):
        PlantParams.from_toml(binary)


def test_other_tables_are_rejected(tmp_path):
    path = tmp_path / "p.toml"
    path.write_text("[plant]\nmass = 3.0\n[gains]\nkp = 1.0\n")
    with pytest.raises(InputError, match="only the table"):
        PlantParams.from_toml(path)


def test_partial_file_takes_defaults(tmp_path):
    path = tmp_path / "p.toml"
    path.write_text("[plant]\nmass = 2500.0\n")
    p = PlantParams.from_toml(path)
    assert p.mass == 2500.0 and p.area == PlantParams().area


def test_save_load_round_trip_is_exact(tmp_path):
    p = PlantParams(leakage=1.234567890123e-11, mass=1999.999999)
    path = tmp_path / "p.toml"
    p.to_toml(path)
    assert PlantParams.from_toml(path) == p


def _positive_floats(meta):
    lo = meta["lo"] if meta["lo"] is not None else -1e12
    hi = meta["hi"] if meta["hi"] is not None else 1e12
    return st.floats(
        min_value=lo,
        max_value=hi,
        allow_nan=False,
        allow_infinity=False,
        exclude_min=meta["lo_open"],
        exclude_max=meta["hi_open"],
    )


@settings(max_examples=60, deadline=None)
@given(st.data())
def test_any_valid_plant_round_trips_through_toml(data):
    values = {}
    for f in PlantParams.quantity_fields():
        values[f.name] = data.draw(_positive_floats(f.metadata), label=f.name)
    if values["supply_pressure"] <= values["return_pressure"]:
        values["supply_pressure"] = values["return_pressure"] * 2 + 1.0
    p = PlantParams(**values)
    text = p.to_toml()
    import tomllib

    assert PlantParams.from_dict(tomllib.loads(text)["plant"]) == p


scalars = st.one_of(
    st.floats(allow_nan=False, allow_infinity=False),
    st.integers(min_value=-(2**63), max_value=2**63 - 1),
    st.booleans(),
    st.text(max_size=20),
)
keys = st.text(min_size=1, max_size=12)


@settings(max_examples=150, deadline=None)
@given(
    st.dictionaries(
        keys, st.one_of(scalars, st.dictionaries(keys, scalars, max_size=4)), max_size=6
    )
)
def test_toml_writer_round_trips_through_tomllib(table):
    import tomllib

    assert tomllib.loads(toml_dumps(table)) == table


@settings(max_examples=150, deadline=None)
@given(text=st.text(max_size=200))
def test_arbitrary_text_fails_only_with_one_line_input_errors(text, tmp_path_factory):
    path = tmp_path_factory.mktemp("t") / "x.toml"
    path.write_text(text, encoding="utf-8")
    try:
        PlantParams.from_toml(path)
    except InputError as exc:
        assert "\n" not in str(exc)


def test_describe_range_mentions_unit():
    meta = dataclasses.fields(PlantParams)[0].metadata
    assert describe_range(meta) == "a finite number > 0 m^2"
