"""Spec loading: the prototype loads, and every kind of bad file gets a message naming the field."""

import math
import tomllib

import pytest

from model_builder.errors import SpecError
from model_builder.spec import DEFAULT_SPEC_PATH, load_spec, spec_from_dict


def prototype() -> dict:
    return tomllib.loads(DEFAULT_SPEC_PATH.read_text())


def test_prototype_has_table1_numbers():
    spec = load_spec()
    assert [lk.length_m for lk in spec.links] == [0.3728, 0.5250, 0.6320]
    assert [lk.mass_kg for lk in spec.links] == [0.1014, 0.1413, 0.1801]
    assert all(lk.flexural_stiffness_nm2 == 21.6 for lk in spec.links)
    assert (spec.mass_b_kg, spec.mass_c_kg) == (72.4e-3, 71.3e-3)
    assert (spec.inertia_a_kgm2, spec.inertia_d_kgm2) == (490e-6, 120e-7)
    assert (spec.rayleigh_mass_1_per_s, spec.rayleigh_stiffness_s) == (8.7e-2, 4.5e-5)
    assert spec.ground_length_m == 0.3588
    assert math.hypot(*spec.pivot_d_m) == pytest.approx(0.3588)


def _edit(path: str, value=None, delete=False) -> dict:
    data = prototype()
    *tables, key = path.split(".")
    node = data
    for t in tables:
        node = node[t]
    if delete:
        del node[key]
    else:
        node[key] = value
    return data


@pytest.mark.parametrize("path, value, delete, field, problem", [
    ("links.crank.length_m", None, True, "links.crank.length_m", "is missing"),
    ("links.coupler.mass_kg", "heavy", False, "links.coupler.mass_kg", "expected a finite number"),
    ("links.follower.length_m", -0.632, False, "links.follower.length_m", "expected a positive"),
    ("ground.branch", 2, False, "ground.branch", "expected \\+1 or -1"),
    ("mesh.erls_elements", [1, 2], False, "mesh.erls_elements", "expected three element counts"),
    ("sensors.crank_gauge_fraction", 1.4, False, "sensors.crank_gauge_fraction", "expected a fraction"),
    ("links.crank.lenght_m", 0.3, False, "links.crank.lenght_m", "unknown field"),
    ("damping.stiffness_proportional_s", -1e-5, False, "damping.stiffness_proportional_s",
     "expected a number >= 0"),
])
def test_bad_field_is_named(path, value, delete, field, problem):
    with pytest.raises(SpecError, match=f"field '{field}': {problem}") as info:
        spec_from_dict(_edit(path, value, delete), "bad.toml")
    assert info.value.field == field
    assert str(info.value).startswith("bad.toml: ")


def test_linkage_that_cannot_assemble():
    data = _edit("links.coupler.length_m", 0.05)   # |BD| = 0.73 m > l2 + l3 at alpha = 0
    with pytest.raises(SpecError, match="field 'links': the linkage cannot assemble at alpha"):
        spec_from_dict(data)


def test_singular_erls_branch_is_refused():
    # D below A on branch +1 assembles, but dx_C/dalpha changes sign within 0-45 deg.
    data = _edit("ground.pivot_angle_deg", -90.0)
    data["ground"]["branch"] = 1
    with pytest.raises(SpecError, match="field 'ground': the ERLS is singular"):
        spec_from_dict(data)


def test_unreadable_and_invalid_files(tmp_path):
    with pytest.raises(SpecError, match="cannot read"):
        load_spec(tmp_path / "missing.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("name = [unclosed\n")
    with pytest.raises(SpecError, match="not valid TOML"):
        load_spec(bad)
