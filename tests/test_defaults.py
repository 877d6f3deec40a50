"""One source of defaults: the built-in spec, read field by field through the tables' dataclasses.

A table dataclass declares how each field is read (``table_field``) and holds no value; the
built-in spec (``model_builder/linkages/trevisani2003.toml``) holds every value, and a spec that
leaves an optional table or field out reads the built-in one.  A default written into a
dataclass too (the ``[monitor]`` CUSUM threshold once survived a x10 mutant that way: the TOML
still said 60) or a field the built-in spec lacks fails here.
"""

import dataclasses
import tomllib

import pytest

from controller.config import FIELD_NAMES as CONTROLLER_FIELDS
from hil.signals import SIGNAL_FIELDS
from model_builder.errors import SpecError
from model_builder.friction import MotorFriction
from model_builder.spec import DEFAULT_SPEC_PATH, builtin_table, load_spec
from model_builder.tables import table_keys
from twin.loop.configuration import (MonitorSettings, ObserverSettings, lockstep_settings,
                                     load_configuration)

TABLES = {"motor": MotorFriction, "monitor": MonitorSettings, "monitor.observer": ObserverSettings}
PROTOTYPE_TEXT = DEFAULT_SPEC_PATH.read_text(encoding="utf-8")


@pytest.mark.parametrize("table", TABLES)
def test_a_table_dataclass_holds_no_value_of_its_own(table):
    cls = TABLES[table]
    declared = set(table_keys(cls).values())
    for f in dataclasses.fields(cls):
        assert f.name in declared, f"{cls.__name__}.{f.name} is not a table_field"
        assert f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING, (
            f"{cls.__name__}.{f.name} has a default in code: its value belongs in the built-in "
            f"spec's [{table}]")


@pytest.mark.parametrize("table, keys", [
    *((t, tuple(table_keys(cls))) for t, cls in TABLES.items()),
    ("controller", CONTROLLER_FIELDS), ("signals", SIGNAL_FIELDS)])
def test_the_built_in_spec_holds_every_field_and_no_other(table, keys):
    held = set(builtin_table(table).table) - {"observer"}
    assert held == set(keys)


def _without(text: str, *tables: str) -> str:
    """The prototype's text without the named top-level tables (and their sub-tables)."""
    kept, skipping = [], False
    for line in text.splitlines(keepends=True):
        if line.startswith("["):
            skipping = line.strip("[]\n").split(".")[0] in tables
        if not skipping:
            kept.append(line)
    return "".join(kept)


def test_a_spec_that_leaves_every_optional_table_out_reads_the_built_in_values(tmp_path):
    bare = tmp_path / "bare.toml"
    bare.write_text(_without(PROTOTYPE_TEXT, "controller", "signals", "monitor", "motor"))
    assert not {"controller", "signals", "monitor", "motor"} & set(tomllib.loads(bare.read_text()))
    built_in, read = load_configuration(), load_configuration(bare)
    assert read.monitor == built_in.monitor and read.observer == built_in.observer
    assert read.controller == built_in.controller and read.signals == built_in.signals
    assert read.linkage.motor_friction == built_in.linkage.motor_friction
    assert read.sources["controller"] == str(DEFAULT_SPEC_PATH)


def test_a_field_left_out_is_the_built_in_one_and_a_given_field_wins(tmp_path):
    monitor, observer = lockstep_settings(
        {"monitor": {"cusum_threshold": 30.0, "observer": {"mesh": [3, 4, 4]}}}, "mine.toml")
    built_in = load_configuration()
    assert monitor == dataclasses.replace(built_in.monitor, cusum_threshold=30.0)
    assert observer == dataclasses.replace(built_in.observer, mesh=(3, 4, 4))
    path = tmp_path / "friction.toml"
    path.write_text(PROTOTYPE_TEXT.replace("coulomb_friction_nm = 0.0",
                                           "coulomb_friction_nm = 0.01"))
    assert load_spec(path).motor_friction == dataclasses.replace(
        built_in.linkage.motor_friction, coulomb_nm=0.01)


@pytest.mark.parametrize("table, problem", [
    ({"spike_sigma": 0.0}, "monitor.spike_sigma.*expected a positive number"),
    ({"noise_floor": [0.5, 1e-4, 5e-5]}, r"monitor.noise_floor.*expected 4 numbers > 0"),
    ({"average_ticks": [1, 8, 101]},
     r"monitor.average_ticks.*expected 3 whole numbers in \[1, 100\]"),
    ({"cusum_treshold": 60.0}, "monitor.cusum_treshold.*unknown field"),
    ({"observer": {"gauge_noise_per_m": [1e-4, -1.0]}},
     r"monitor.observer.gauge_noise_per_m.*>= 0"),
    ({"observer": 3}, "monitor.observer.*expected a table"),
])
def test_a_wrong_field_is_named_with_the_users_file(table, problem):
    with pytest.raises(SpecError, match=problem) as info:
        lockstep_settings({"monitor": table}, "mine.toml")
    assert info.value.source == "mine.toml"
