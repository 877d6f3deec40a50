"""The Plant contract held by every plant: status, time and counters, and one place that moves
them (model_builder.plant.SteppedPlant._record), as scipy's OdeSolver.step has one."""

import ast
import math
from pathlib import Path

import numpy as np
import pytest

from model_builder.erls import ErlsPlant
from model_builder.errors import ArgumentError, PlantStateError, SolverError
from model_builder.exudyn_model import ExudynPlant
from model_builder.plant import Plant, SteppedPlant
from model_builder.spec import load_spec
from tests.test_loop import RigidCrank

SPEC = load_spec()
T = 2e-3
MOVED = {"t_s", "n_steps", "status", "message"}
PLANTS = {"fake": lambda **kw: RigidCrank(**kw),
          "erls": lambda: ErlsPlant(SPEC, (1, 2, 2)),
          "exudyn": lambda: ExudynPlant(SPEC, (2, 3, 3), max_step_s=5e-4)}


@pytest.mark.parametrize("name", PLANTS)
def test_a_plant_keeps_the_status_time_and_counters_of_the_contract(name):
    plant = PLANTS[name]()
    assert isinstance(plant, Plant) and (plant.status, plant.t_s, plant.n_steps) == ("unset", 0, 0)
    with pytest.raises(PlantStateError, match="reset"):
        plant.advance(0.0, T)
    first = plant.reset(0.0)
    assert (plant.status, first.t_s, plant.t_s, plant.n_steps) == ("running", 0.0, 0.0, 0)
    assert first.alpha_rad == pytest.approx(0.0, abs=1e-9)
    hold = plant.holding_torque_nm
    for k in range(1, 6):
        m = plant.advance(hold, T)
        assert m.t_s == plant.t_s == pytest.approx(k * T, rel=1e-12)
    # the motor's holding torque holds the equilibrium it was computed for (rest stays rest)
    assert abs(m.alpha_rad) < 1e-6 and plant.n_steps >= 5
    for torque, dt, field in ((math.nan, T, "torque_nm"), (hold, 0.0, "dt_s"),
                              (hold, math.inf, "dt_s")):
        with pytest.raises(ArgumentError, match=field):
            plant.advance(torque, dt)
    assert plant.t_s == pytest.approx(5 * T) and plant.status == "running"
    plant.reset(0.1)
    assert (plant.status, plant.t_s, plant.n_steps) == ("running", 0.0, 0)


def test_a_failed_step_leaves_the_plant_failed_where_it_stopped_until_a_reset():
    plant = RigidCrank(fail_at=3)
    plant.reset(0.0)
    for _ in range(3):
        plant.advance(1.0, T)
    with pytest.raises(SolverError, match="test failure"):
        plant.advance(1.0, T)
    assert (plant.status, plant.message, plant.n_steps) == ("failed", "test failure", 3)
    assert plant.t_s == pytest.approx(3 * T)
    with pytest.raises(PlantStateError, match="failed: test failure"):
        plant.advance(1.0, T)
    plant.reset(0.0)
    assert plant.status == "running" and plant.message == ""


def test_the_erls_plants_other_doors_move_time_and_counters_as_advance_does():
    a, b = ErlsPlant(SPEC, (1, 2, 2)), ErlsPlant(SPEC, (1, 2, 2), link_points=False)
    with pytest.raises(PlantStateError):
        b.advance_signals(1.0, T)
    with pytest.raises(PlantStateError):
        b.add_to_state(np.zeros(b.model.n_dof), np.zeros(b.model.n_dof))
    a.reset(0.0)
    b.reset(0.0)
    for k in range(4):
        a.advance(a.holding_torque_nm + 0.1 * k, T)
        b.advance_signals(b.holding_torque_nm + 0.1 * k, T)
        assert (a.t_s, a.n_steps, a.n_iterations) == (b.t_s, b.n_steps, b.n_iterations)
    before = (b.t_s, b.n_steps, b.status)
    b.add_to_state(np.full(b.model.n_dof, 1e-9), np.zeros(b.model.n_dof))
    assert (b.t_s, b.n_steps, b.status) == before              # a correction is not a step
    b.account(3, T, 12, 13)
    assert b.t_s == a.t_s + T + T + T and b.n_steps == a.n_steps + 12
    assert b.n_iterations == a.n_iterations + 13
    message = b.fail(2, T)
    assert b.status == "failed" and b.message == message and "Newton" in message
    assert b.n_steps == a.n_steps + 14 and b.t_s == pytest.approx(a.t_s + 3 * T
                                                                  + 2 * b.max_step_s)
    with pytest.raises(PlantStateError):
        b.account(1, T, 1, 1)


def _assignments(path: Path) -> dict[str, set[str]]:
    """Method -> the contract attributes it assigns (``self.t_s = ...``, ``+=``)."""
    found: dict[str, set[str]] = {}
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.FunctionDef):
            for sub in ast.walk(node):
                targets = (sub.targets if isinstance(sub, ast.Assign) else [sub.target]
                           if isinstance(sub, ast.AugAssign) else [])
                for t in targets:
                    for leaf in (t.elts if isinstance(t, ast.Tuple) else [t]):
                        if (isinstance(leaf, ast.Attribute) and leaf.attr in MOVED
                                and getattr(leaf.value, "id", "") == "self"):
                            found.setdefault(node.name, set()).add(leaf.attr)
    return found


def test_only_reset_and_record_move_status_time_and_counters():
    """Every plant of model_builder: the contract's attributes are assigned in
    SteppedPlant.__init__, reset (start) and _record (after a step), and in the ERLS plant's
    restore (a snapshot put back whole, an FMU's setFMUstate), nowhere else."""
    root = Path(__file__).resolve().parent.parent / "model_builder"
    plants = [p for p in root.rglob("*.py") if "SteppedPlant" in p.read_text(encoding="utf-8")]
    assert {"plant.py", "exudyn_model.py"} <= {p.name for p in plants}
    doors = {root / "plant.py": {"__init__", "reset", "_record"},
             root / "erls" / "plant.py": {"restore"}}
    for path in plants:
        allowed = doors.get(path, set())
        movers = _assignments(path)
        assert set(movers) <= allowed, f"{path.relative_to(root)}: {movers}"
    assert SteppedPlant._record.__qualname__ == "SteppedPlant._record"
