"""ErlsPlant.snapshot/restore: the state an FMU's getFMUstate/setFMUstate carries."""

import numpy as np
import pytest

from model_builder.erls import ErlsPlant
from model_builder.errors import ArgumentError
from model_builder.spec import load_spec


def _run(plant, n_ticks, torque_nm):
    return [plant.advance(plant.holding_torque_nm + torque_nm, 2e-3).alpha_rad
            for _ in range(n_ticks)]


def test_a_restored_plant_repeats_its_steps_bit_for_bit():
    """Everything the next steps depend on (integrator rows, the Newton contraction estimate
    and its age, counters) is in the snapshot: the same steps give the same numbers exactly,
    also on a second plant of the same spec."""
    plant = ErlsPlant(load_spec())
    plant.reset(0.0)
    _run(plant, 13, 0.4)                    # the rate estimate is mid-way through its 16 steps
    saved = plant.snapshot()
    first = _run(plant, 40, 0.4)
    counters = (plant.t_s, plant.n_steps, plant.n_iterations)
    plant.restore(saved)
    assert _run(plant, 40, 0.4) == first
    assert (plant.t_s, plant.n_steps, plant.n_iterations) == counters
    other = ErlsPlant(load_spec())
    other.restore(saved)
    assert _run(other, 40, 0.4) == first


def test_a_snapshot_is_a_copy_and_checks_its_mesh():
    plant = ErlsPlant(load_spec())
    plant.reset(0.0)
    saved = plant.snapshot()
    x0 = saved.integrator[0].copy()
    _run(plant, 5, 0.4)
    assert np.array_equal(saved.integrator[0], x0)
    with pytest.raises(ArgumentError, match="snapshot: expected a snapshot of a plant"):
        ErlsPlant(load_spec(), (1, 2, 2)).restore(saved)
