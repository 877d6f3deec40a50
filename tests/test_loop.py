"""The shared loop's mechanics on a plant it knows only through the Plant protocol."""

import math

import numpy as np
import pytest

from controller.config import load_controller_config
from controller.scheme import PaperController
from hil.signals import dac_to_torque, load_signal_config, torque_to_dac
from model_builder.errors import PlantStateError, SolverError
from model_builder.rigid import gravity_torque_nm
from model_builder.plant import Measurement, SteppedPlant
from model_builder.spec import DEFAULT_SPEC_PATH, load_spec
from controller.references import BackAndForth, Staircase, StepReference, sampled
from twin.loop.discrete import ControlLoop, ticks_for

SPEC = load_spec()
SIGNALS = load_signal_config(DEFAULT_SPEC_PATH)
T = 2e-3


class RigidCrank(SteppedPlant):
    """J alpha'' = torque - gravity_torque(alpha), gravity frozen over each interval (test plant).

    Records every (torque, dt) it is given; fails on purpose at ``fail_at`` (a call count).
    """

    name = "rigid-crank"

    def __init__(self, inertia_kgm2: float = 0.03, fail_at: int = -1) -> None:
        super().__init__()
        self.inertia = inertia_kgm2
        self.fail_at = fail_at
        self.calls: list[tuple[float, float]] = []

    def _reset_impl(self, alpha0_rad: float):
        self.alpha, self.omega = alpha0_rad, 0.0
        self.calls.clear()
        return self._measure(0.0), gravity_torque_nm(SPEC, alpha0_rad)

    def _advance_impl(self, torque_nm: float, dt_s: float):
        if len(self.calls) == self.fail_at:
            return None, 0, 0.0, "test failure"
        self.calls.append((torque_nm, dt_s))
        acc = (torque_nm - gravity_torque_nm(SPEC, self.alpha)) / self.inertia
        self.alpha += self.omega * dt_s + 0.5 * acc * dt_s**2
        self.omega += acc * dt_s
        return self._measure(self.t_s + dt_s), 1, dt_s, ""

    def _measure(self, t_s: float) -> Measurement:
        return Measurement(t_s, self.alpha, 0.01, 0.0, -0.005)


def make_loop(plant, **kw) -> ControlLoop:
    ctl = PaperController(load_controller_config(DEFAULT_SPEC_PATH), SPEC)
    ref = StepReference(0.0, math.radians(45.0), 0.1)
    return ControlLoop(plant, ctl, SIGNALS, ref, **kw)


def test_ticks_for_covers_both_ends():
    assert ticks_for(1.5, T) == 751
    assert ticks_for(0.1, T) == 51


def test_step_reference_switches_at_its_instant():
    ref = StepReference(0.0, 1.0, 0.1)
    assert ref(49 * T) == 0.0 and ref(50 * T) == 1.0


def test_records_every_tick_and_holds_the_delivered_torque():
    plant = RigidCrank()
    loop = make_loop(plant)
    loop.reset(0.0)
    records = loop.run(80)
    assert [r.k for r in records] == list(range(80))
    assert [r.t_s for r in records] == pytest.approx([k * T for k in range(80)])
    assert [r.reference_rad for r in records[49:51]] == [0.0, math.radians(45.0)]
    for r, (torque, dt) in zip(records, plant.calls):
        assert dt == T
        assert r.torque_nm == torque == dac_to_torque(r.dac_code, SIGNALS)
        assert r.dac_code == torque_to_dac(r.terms.total_nm, SIGNALS)
        assert r.plant.t_s == pytest.approx(r.t_s)
    assert records[0].terms.total_nm == pytest.approx(gravity_torque_nm(SPEC, 0.0))
    assert records[50].terms.error_sectors == 2048.0


class SkippingRig(RigidCrank):
    """A rig seen by a host that falls behind: every 10th frame is superseded by the next, so
    the loop's tick there spans two of the rig's ticks."""

    def _reset_impl(self, alpha0_rad: float):
        self.skipped_s = 0.0
        return super()._reset_impl(alpha0_rad)

    def _advance_impl(self, torque_nm: float, dt_s: float):
        m, n, h, why = super()._advance_impl(torque_nm, dt_s)
        if len(self.calls) % 10 == 0:
            self.skipped_s += dt_s
        return self._measure(m.t_s + self.skipped_s), n, h, why


def test_a_loop_on_the_rig_clock_follows_the_rig_through_skipped_frames():
    """On a rig the reference runs on the rig's time: with 4 frames skipped by then, the
    paper's step comes at loop tick 46, exactly at the rig's 0.1 s (k T would say 0.092 s)."""
    plant = SkippingRig()
    loop = make_loop(plant, rig_clock=True)
    loop.reset(0.0)
    records = loop.run(80)
    assert [r.t_s for r in records] == [r.plant.t_s for r in records]
    step = next(r for r in records if r.reference_rad > 0.0)
    assert step.k == 46 and step.t_s == pytest.approx(0.1)
    assert records[45].t_s < 0.1


def test_twins_get_the_same_torque_and_are_recorded():
    plant, twin = RigidCrank(), RigidCrank(inertia_kgm2=0.05)
    loop = make_loop(plant, twins=[twin])
    loop.reset(0.0)
    records = loop.run(100)
    assert plant.calls == twin.calls
    late = records[-1]
    assert late.twins[0].alpha_rad < late.plant.alpha_rad      # the heavier twin lags
    assert "twin0_alpha_rad" in late.as_row()


def test_sink_sees_each_record_before_the_plant_advances():
    plant = RigidCrank(fail_at=60)
    seen = []
    loop = make_loop(plant, sink=lambda r: seen.append((r.k, len(plant.calls))))
    loop.reset(0.0)
    with pytest.raises(SolverError):
        loop.run(100)
    assert seen == [(k, k) for k in range(61)]          # tick 60 logged, then its plant failed
    assert loop.status == "failed" and "tick 60" in loop.message
    with pytest.raises(PlantStateError, match="failed"):
        loop.tick()


def test_tick_before_reset_is_refused():
    with pytest.raises(PlantStateError, match="reset"):
        make_loop(RigidCrank()).tick()


def test_closed_loop_on_a_rigid_crank_reaches_the_reference():
    """Gravity exactly compensated, so P + D + I alone settle the crank on 45 deg."""
    loop = make_loop(RigidCrank())
    loop.reset(0.0)
    records = loop.run(ticks_for(1.5, T))
    assert abs(records[-1].sensed.sectors - 2048) <= 20        # 0.44 deg
    row = records[-1].as_row()
    assert row["alpha_rad"] == pytest.approx(math.radians(45.0), abs=math.radians(0.5))


@pytest.mark.parametrize("reference", [
    StepReference(0.0, 0.785, 0.1), BackAndForth(0.0, 0.785, 0.1, 2.0),
    BackAndForth(-0.2, 0.3, 0.05, 0.25), Staircase(0.0, (0.1, 0.5, 0.502), (0.3, -0.2, 0.5))])
def test_a_reference_sampled_for_a_run_is_its_calls_tick_by_tick(reference):
    """The compiled loop samples the reference once per run (``sampled``) where the Python
    loop calls it every tick: the same value at every k T, the steps' own ticks included
    (their times are whole ticks, where k T's round-off decides the side), and any callable
    without ``samples`` is called."""
    T = 2e-3
    times = np.arange(5001) * T
    calls = [reference(k * T) for k in range(5001)]
    assert sampled(reference, times).tolist() == calls
    assert sampled(lambda t: reference(t), times).tolist() == calls
