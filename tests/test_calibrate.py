"""Calibration of the twin from a rig's logs (``twin calibrate``), and the motor friction it needs.

* the spec's optional ``[motor]`` table: absent or zero is no friction, errors name the field;
* the friction law is the plant's input in every loop: the compiled loop and the Python loop give
  the same ticks with friction, a viscous shaft dissipates, the emulated rig runs the same law;
* the calibrated spec keeps the base file's text but the fitted numbers (old values in comments);
* identifiability on Jacobians with known structure: a ratio-only pair and a dead column are
  reported, a linear model's covariance is its analytic one;
* recovery: logs of a rig the calibrator does not know -- the ERLS itself (fast), the Exudyn
  emulator with a drawn profile (slow) -- calibrated back within the reported uncertainties, 2 % on
  EJ, 10 % on friction; modes within 0.3 %;
* on the calibrated spec the lockstep twin's residuals on the same rig drop, and every fault of
  the lockstep issue is still named (slow).
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from controller.scheme import PaperController
from hil.emulated_rig import EmulatedRig
from hil.faults import parse_faults
from hil.protocol import Frame, FrameStatus
from hil.rig_modes import rig_modes
from hil.rig_profile import load_rig_profile, motor_friction, rig_spec_text
from hil.signals import dac_to_torque, decode_sensors, rad_to_sectors, torque_to_dac
from model_builder.engines import compute_modes
from model_builder.erls import ErlsPlant
from model_builder.errors import ArgumentError, SpecError
from model_builder.friction import MotorFriction, friction_torque_nm, sampling_divisions
from model_builder.spec import DEFAULT_SPEC_PATH, load_spec
from model_builder.spec_text import edited_spec_text
from twin.calibration.evaluate import residual_vector
from twin.calibration.fit import fit, serial_evaluator
from twin.calibration.identifiability import assess
from twin.calibration.parameters import (DEFAULT_PARAMETERS, fit_parameters, implausible,
                                         parse_names)
from twin.calibration.commission import commissioning_reference
from twin.calibration.logs import LoadedLog
from twin.calibration.session import finish, prepare, prepare_loaded
from twin.calibration.table4 import step_features
from twin.loop.configuration import load_configuration
from twin.loop.experiments import LOCKSTEP_REFERENCE, PAPER_STEP, run_step
from twin.lockstep.rig_run import LockstepWatch
from twin.logs.unpaced import unpaced_frames
from twin.logs.run_log import RunLogger
from twin.studies.document import configuration_from_text

CONFIG = load_configuration()
SPEC = CONFIG.linkage
PROFILE = load_rig_profile()
SPEC_TEXT = DEFAULT_SPEC_PATH.read_text(encoding="utf-8")


def spec_file(tmp_path: Path, text: str, name: str = "spec.toml") -> Path:
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    return path


def with_motor(text: str, table: str) -> str:
    """The prototype's text with its [motor] table replaced by ``table``."""
    start = text.index("[motor]")
    end = text.index("\n[", start + 1)
    return text[:start] + table + text[end:]


# --- the [motor] table ------------------------------------------------------------------------

def test_the_prototype_and_a_spec_without_motor_have_no_friction(tmp_path):
    assert SPEC.motor_friction.is_zero
    bare = spec_file(tmp_path, with_motor(SPEC_TEXT, ""))
    assert load_spec(bare).motor_friction == SPEC.motor_friction


@pytest.mark.parametrize("table, field", [
    ("[motor]\ncoulomb_friction_nm = -0.01\n", "motor.coulomb_friction_nm"),
    ("[motor]\nviscous_friction_nm_s_per_rad = \"a lot\"\n",
     "motor.viscous_friction_nm_s_per_rad"),
    ("[motor]\nfriction_smoothing_rad_per_s = 0.0\n", "motor.friction_smoothing_rad_per_s"),
    ("[motor]\nstiction_nm = 0.1\n", "motor.stiction_nm"),
])
def test_bad_motor_fields_are_named(tmp_path, table, field):
    with pytest.raises(SpecError, match=field.replace(".", r"\.")):
        load_spec(spec_file(tmp_path, with_motor(SPEC_TEXT, table + "\n")))


def test_friction_is_read(tmp_path):
    path = spec_file(tmp_path, with_motor(SPEC_TEXT, "[motor]\ncoulomb_friction_nm = 0.03\n"
                                                     "viscous_friction_nm_s_per_rad = 2e-4\n\n"))
    assert load_spec(path).motor_friction == MotorFriction(0.03, 2e-4, 0.2)


# --- the friction law in the plant --------------------------------------------------------------

def test_one_law_for_the_rig_and_the_twin():
    """The emulated rig's drive holds the profile's numbers in the law of
    model_builder.friction, the twin's; that law is -(Tc tanh(w / w_s) + b w)."""
    rig = EmulatedRig(SPEC, PROFILE, CONFIG.signals)
    assert rig.friction == motor_friction(PROFILE) == MotorFriction(
        PROFILE.coulomb_friction_nm, PROFILE.viscous_friction_nm_s_per_rad,
        PROFILE.friction_smoothing_rad_per_s)
    for w in (-3.0, -0.05, 0.0, 0.01, 0.2, 7.0):
        expected = -(0.02 * math.tanh(w / 0.2) + 2e-4 * w)
        assert friction_torque_nm(w, rig.friction) == pytest.approx(expected, rel=1e-15,
                                                                    abs=1e-18)


def test_sampling_divisions_bound_the_held_friction():
    """Each held sample removes at most half of the hub's speed on J_A: the default profile's
    friction at T = 2 ms (fraction 0.41) is one sample, ten times steeper is nine."""
    friction = MotorFriction(0.02, 2e-4, 0.2)
    assert sampling_divisions(friction, SPEC.inertia_a_kgm2, 2e-3) == 1
    steep = MotorFriction(0.2, 2e-3, 0.2)
    n = sampling_divisions(steep, SPEC.inertia_a_kgm2, 2e-3)
    assert steep.slope_at_rest_nm_s_per_rad * 2e-3 / n / SPEC.inertia_a_kgm2 <= 0.5 < (
        steep.slope_at_rest_nm_s_per_rad * 2e-3 / (n - 1) / SPEC.inertia_a_kgm2)


def _friction_spec(coulomb: float, viscous: float):
    return replace(SPEC, motor_friction=MotorFriction(coulomb, viscous, 0.2))


def test_a_viscous_shaft_dissipates_its_energy():
    """A torque pulse, then the holding torque: with viscous friction on the shaft the energy
    left (kinetic + gravity + strain) is below the frictionless plant's."""
    energies = []
    for spec in (SPEC, _friction_spec(0.0, 5e-3)):
        plant = ErlsPlant(spec, (2, 3, 3), max_step_s=5e-4, link_points=False)
        plant.reset(0.0)
        hold = plant.holding_torque_nm
        for k in range(150):
            plant.advance(hold + (0.3 if k < 20 else 0.0), 2e-3)
        energies.append(sum(plant.energies()))
    assert energies[1] < energies[0]


def test_friction_torque_is_the_law_at_the_start_rate():
    """Each interval's friction is the law at the hub's rate d alpha/dt at its start, held."""
    plant = ErlsPlant(_friction_spec(0.02, 5e-3), (2, 3, 3), max_step_s=5e-4,
                      link_points=False)
    plant.reset(0.0)
    hold = plant.holding_torque_nm
    for _ in range(40):
        rate = _hub_rate(plant)
        plant.advance(hold + 0.5, 2e-3)
        assert plant.friction_torque_nm == pytest.approx(
            friction_torque_nm(rate, plant.spec.motor_friction), rel=1e-9, abs=1e-15)


def _hub_rate(plant: ErlsPlant) -> float:
    """d alpha / dt of the plant's state: qdot + phidot_A (rad/s)."""
    x, v = plant.state
    before = plant.alpha_rad
    plant.set_state(x + 1e-6 * v, v)
    rate = (plant.alpha_rad - before) / 1e-6
    plant.set_state(x, v)
    return rate


def test_the_compiled_loop_and_the_python_loop_agree_with_friction():
    """The paper's step on a plant with friction: the compiled loop (twin.loop.compiled) gives the
    Python loop's ticks (as tests/test_fast_paths.py checks without friction), and the friction
    lowers the overshoot."""
    spec = _friction_spec(0.05, 1e-3)
    configuration = replace(CONFIG, linkage=spec)
    fast = run_step(configuration, compiled=True).columns()
    slow = run_step(configuration, compiled=False).columns()
    for key in ("alpha_rad", "c1_per_m", "c3_per_m", "torque_nm"):
        assert np.max(np.abs(fast[key] - slow[key])) <= 1e-9 * (1.0 + np.max(np.abs(slow[key])))
    plain = run_step(CONFIG).columns()
    assert np.max(fast["alpha_rad"]) < np.max(plain["alpha_rad"])


# --- the calibrated spec's text ----------------------------------------------------------------

def test_only_the_fitted_numbers_change_and_their_old_values_are_kept():
    values = {"links.crank.flexural_stiffness_nm2": 21.8734567,
              "motor.coulomb_friction_nm": 0.0213,
              "damping.stiffness_proportional_s": 4.1e-5}
    text = edited_spec_text(SPEC_TEXT, values, "test")
    old, new = SPEC_TEXT.splitlines(), text.splitlines()
    assert len(old) == len(new)
    changed = [(a, b) for a, b in zip(old, new) if a != b]
    assert len(changed) == 3
    crank = next(b for a, b in changed if "flexural" in b)
    assert crank.startswith("flexural_stiffness_nm2 = 21.8735")
    assert crank.endswith("# EJ; was 21.6 (test)")
    assert "was 4.5e-5" in next(b for a, b in changed if "stiffness_proportional" in b)
    document = tomllib.loads(text)
    assert document["links"]["crank"]["flexural_stiffness_nm2"] == 21.8735
    assert document["links"]["coupler"]["flexural_stiffness_nm2"] == 21.6
    assert document["motor"]["coulomb_friction_nm"] == 0.0213
    assert configuration_from_text(text).linkage.motor_friction.coulomb_nm == 0.0213


def test_a_missing_motor_table_is_added():
    text = edited_spec_text(with_motor(SPEC_TEXT, ""), {"motor.coulomb_friction_nm": 0.02},
                            "test")
    assert tomllib.loads(text)["motor"] == {"coulomb_friction_nm": 0.02}
    assert configuration_from_text(text).linkage.motor_friction.coulomb_nm == 0.02


def test_a_key_in_an_unusual_layout_is_refused():
    """A quoted key is not edited in place: the result would not be the spec's."""
    text = SPEC_TEXT.replace("mass_b_kg = 72.4e-3", "\"mass_b_kg\" = 72.4e-3")
    with pytest.raises(SpecError, match="does not parse back"):
        edited_spec_text(text, {"joints.mass_b_kg": 0.08}, "test")


# --- parameters and identifiability -------------------------------------------------------------

def test_parameter_names():
    assert parse_names(None) == DEFAULT_PARAMETERS
    assert parse_names("crank_ej, coulomb") == ("links.crank.flexural_stiffness_nm2",
                                                "motor.coulomb_friction_nm")
    assert parse_names("joints.inertia_a_kgm2") == ("joints.inertia_a_kgm2",)
    with pytest.raises(ArgumentError, match="once"):
        parse_names("crank_ej,links.crank.flexural_stiffness_nm2")
    with pytest.raises(ArgumentError, match="comma-separated"):
        parse_names("crank_ej,,coulomb")


def test_an_ej_beyond_a_physical_spread_is_not_a_calibration():
    """A link's EJ moved by more than the 25 % its modulus and section allow is reported (it
    absorbs model error); 20 % is a calibration; friction, which starts at zero, has no limit."""
    document = tomllib.loads(SPEC_TEXT)
    parameters = fit_parameters(document, parse_names("crank_ej,coupler_ej,coulomb"))
    x = np.array([-0.2, 0.8, 5.0])
    wild = implausible(parameters, x, np.ones(3, bool))
    assert list(wild) == ["coupler_ej"] and "+80%" in wild["coupler_ej"]
    assert implausible(parameters, x, np.array([True, False, True])) == {}


def _linear_problem(seed: int = 1, n: int = 600):
    rng = np.random.default_rng(seed)
    A = rng.standard_normal((n, 3)) * np.array([5.0, 2.0, 1.0])
    noise = rng.standard_normal(n)
    return A, noise, np.repeat(np.arange(6), n // 6)


def test_a_linear_models_covariance_is_its_analytic_one():
    """r = A dx + e, e white of unit variance: the reported standard deviations are those of
    (A^T A)^-1 (to the sampling error of s^2, a few %), and the scatter between six segments
    agrees within its own sampling error (a factor ~1.5 with six)."""
    A, noise, segments = _linear_problem()
    result = assess(A, noise, segments, ("a", "b", "c"))
    exact = np.sqrt(np.diag(np.linalg.inv(A.T @ A)))
    assert result.determined.all()
    assert result.std_x == pytest.approx(exact, rel=0.1)
    assert np.all(result.std_jackknife_x < 2.5 * exact)
    assert np.all(result.std_jackknife_x > exact / 2.5)


def test_a_ratio_and_a_dead_column_are_reported_not_fitted():
    """Columns 0 and 1 enter only as their ratio (proportional columns: d ln EJ - d ln m),
    column 3 not at all: one of the pair and the dead one are left out, with the reason."""
    A, noise, segments = _linear_problem()
    J = np.column_stack([A[:, 0], -A[:, 0], A[:, 1], np.zeros(A.shape[0])])
    result = assess(J, noise, segments, ("ej", "mass", "other", "dead"))
    assert list(result.determined) == [False, True, True, False] or \
        list(result.determined) == [True, False, True, False]
    pair = "ej" if not result.determined[0] else "mass"
    assert "combination" in result.reasons[pair]
    assert "+0.71 d(ej)" in result.reasons[pair] or "-0.71 d(ej)" in result.reasons[pair]
    assert "do not depend" in result.reasons["dead"]
    assert abs(result.weakest_direction["ej"]) == pytest.approx(abs(
        result.weakest_direction["mass"]))


def test_a_barely_visible_parameter_is_reported():
    A, noise, segments = _linear_problem()
    J = np.column_stack([A[:, 0], A[:, 1], 1e-3 * A[:, 2]])
    result = assess(J, noise, segments, ("a", "b", "faint"))
    assert list(result.determined) == [True, True, False]
    assert "barely" in result.reasons["faint"]


# --- logs --------------------------------------------------------------------------------------

def erls_rig_log(path: Path, spec, duration_s: float = 1.2) -> Path:
    """A ``twin step``-style log (the simulated signal chain) of an ERLS rig of ``spec`` on the
    lockstep twin's mesh and step: a rig whose model class is the twin's."""
    configuration = replace(CONFIG, linkage=spec)
    plant = ErlsPlant(spec, CONFIG.observer.mesh, max_step_s=CONFIG.observer.max_step_s)
    with RunLogger(path, CONFIG) as logger:
        run_step(configuration, plant=plant, sink=logger.tick_record,
                 experiment=replace(PAPER_STEP, duration_s=duration_s))
    return path


def emulator_log(path: Path, profile, duration_s: float, faults: tuple[str, ...] = (),
                 seed: int = 2003) -> Path:
    """The Exudyn emulator with ``profile`` under the paper's controller on the lockstep
    reference, in this process (no UDP), its frames written by the run logger as ``twin run``
    writes them."""
    spec, signals, T = CONFIG.linkage, CONFIG.signals, CONFIG.sampling_time_s
    rig = EmulatedRig(spec, profile, signals, faults=parse_faults(list(faults)), seed=seed)
    controller = PaperController(CONFIG.controller, spec)
    sample = rig.reset(0.0)
    sensed = decode_sensors(sample.frame, 0, signals)
    controller.reset(0.0, sensed.sectors, sensed.c1_per_m, sensed.c3_per_m)
    with RunLogger(path, CONFIG, real_time=False) as logger:
        for k in range(round(duration_s / T)):
            terms = controller.step(rad_to_sectors(LOCKSTEP_REFERENCE(k * T), signals),
                                    sensed.sectors, sensed.alpha_rad, sensed.c1_per_m,
                                    sensed.c3_per_m)
            sample = rig.tick(torque_to_dac(terms.total_nm, signals), k, enable=k == 0,
                              clear_trip=k == 0)
            sensed = decode_sensors(sample.frame, sensed.sectors, signals)
            status = FrameStatus.EMULATOR | (FrameStatus.DRIVE_ENABLED if sample.drive_enabled
                                             else FrameStatus(0))
            frame = Frame(sample.k, round(sample.t_s * 1e9), sample.frame.encoder_count,
                          sample.frame.adc_c1, sample.frame.adc_c3, sample.dac_code, k, 0,
                          status)
            logger.rig_frame(sample.t_s, frame, sensed, dac_to_torque(sample.dac_code, signals),
                             LOCKSTEP_REFERENCE(sample.t_s))
    return path


def test_a_step_log_is_one_segment_from_rest(tmp_path):
    """The paper's step at 0.1 s: one segment starting 20 ms before it at the rig's angle, the
    torque of each tick the one the loop computed at its start (a simulated log)."""
    log = erls_rig_log(tmp_path / "run.mcap", SPEC, duration_s=0.8)
    prepared = prepare([log], None, ("links.crank.flexural_stiffness_nm2",))
    (segment,) = prepared.problem.data.segments
    assert segment.t0_s == pytest.approx(0.08)
    assert segment.alpha0_rad == pytest.approx(0.0, abs=1e-3)
    assert segment.n_ticks == 250
    assert prepared.logs[0].torque_lag == 0
    # On the rig's own spec the twin reproduces the frames to their quantisation.
    r = residual_vector(prepared.problem, np.zeros(1))
    assert np.sqrt(np.mean(r ** 2)) < 2.0


def test_recovery_on_an_erls_rig(tmp_path):
    """An ERLS rig 3 % stiffer crank, 2 % softer follower, with friction the spec does not
    have: the calibrated values are the rig's within their reported uncertainty (3 s.d.), and
    within 0.5 % (EJ) and 5 % (Coulomb friction); the twin then explains the frames down to
    their noise (Birge ratio ~1).  The viscous friction is held to its uncertainty alone: one
    step's 0.5 s determines it to ~18 % at the frames' noise ((J^T J)^-1 at the truth)."""
    truth = {"links.crank.flexural_stiffness_nm2": 21.6 * 1.03,
             "links.follower.flexural_stiffness_nm2": 21.6 * 0.98,
             "motor.coulomb_friction_nm": 0.03, "motor.viscous_friction_nm_s_per_rad": 4e-4}
    rig_spec = replace(SPEC, crank=replace(SPEC.crank, flexural_stiffness_nm2=21.6 * 1.03),
                       follower=replace(SPEC.follower, flexural_stiffness_nm2=21.6 * 0.98),
                       motor_friction=MotorFriction(0.03, 4e-4, 0.2))
    log = erls_rig_log(tmp_path / "run.mcap", rig_spec)
    prepared = prepare([log], None, tuple(truth))
    result = fit(prepared.problem, serial_evaluator())
    _, summary = finish(prepared, result)
    for p in summary["parameters"]:
        assert p["fitted"], p
        error = p["estimate"] - truth[p["path"]]
        assert abs(error) <= 3.0 * p["std"], p
        if "viscous" not in p["path"]:
            limit = 0.005 if "stiffness" in p["path"] else 0.05
            assert abs(error) <= limit * truth[p["path"]], p
    assert summary["identifiability"]["after"]["birge_ratio"] < 1.5
    after, before = summary["residual_rms"]["after"], summary["residual_rms"]["before"]
    assert all(after[k] < before[k] for k in after)


@pytest.mark.slow
def test_the_modal_twin_recovers_the_stiffnesses_of_an_erls_rig(tmp_path):
    """``--model erls-modal`` fits the modal ERLS twin to the same ERLS rig (3 % stiffer crank,
    2 % softer follower).  Its own model error against the full ERLS (~0.3 % of C1's range)
    is above the gauges' noise, so it leans on the estimates (the crank's EJ by ~1 %); the
    report says so: the twin's discretisation in the uncertainty is the shift to the full
    ERLS on a finer mesh, and the rig's values lie within 3 reported s.d., within 1.5 %."""
    truth = {"links.crank.flexural_stiffness_nm2": 21.6 * 1.03,
             "links.follower.flexural_stiffness_nm2": 21.6 * 0.98}
    rig_spec = replace(SPEC, crank=replace(SPEC.crank, flexural_stiffness_nm2=21.6 * 1.03),
                       follower=replace(SPEC.follower, flexural_stiffness_nm2=21.6 * 0.98))
    log = erls_rig_log(tmp_path / "run.mcap", rig_spec)
    prepared = prepare([log], None, tuple(truth), model="erls-modal")
    assert prepared.problem.model == "erls-modal"
    result = fit(prepared.problem, serial_evaluator())
    _, summary = finish(prepared, result)
    assert summary["twin"]["model"] == "erls-modal"
    for p in summary["parameters"]:
        assert p["fitted"], p
        error = p["estimate"] - truth[p["path"]]
        assert abs(error) <= 3.0 * p["std"], p
        assert abs(error) <= 0.015 * truth[p["path"]], p
        assert p["mesh_shift"] > 0.5 * abs(error), p        # the shift is what accounts for it


# --- Table 4's experimental row ----------------------------------------------------------------

def test_friction_on_the_plant_lowers_the_steps_overshoot():
    """The step experiment's task: friction on the plant, the controller of the base spec; the
    overshoot falls with the Coulomb friction (energy taken out of the move)."""
    paths = ("motor.coulomb_friction_nm",)
    overshoot = [step_features(SPEC_TEXT, paths, {paths[0]: tc})["overshoot_pct"]
                 for tc in (0.0, 0.05, 0.15)]
    assert overshoot[0] > overshoot[1] > overshoot[2]


# --- the emulator (slow) -----------------------------------------------------------------------

FAULT_AT_S = 3.0
FAULTS = [("gauge-bias=C3:+0.02", "C3", "sensor", "C3", 0.2),
          ("encoder-glitch=100", "alpha", "sensor", "encoder", 0.2),
          ("torque-gain=-15%", "torque", "actuator", "drive", 0.5),
          ("follower-stiffness=-10%", "C3", "stiffness", "follower", 1.0),
          ("tip-mass=+0.05kg", "C1", "load", "tip", 1.0)]


def drawn_profile(seed: int):
    """The default profile with the links' EJ and the drive's friction changed by drawn
    amounts: EJ factors in [0.95, 1.05], Coulomb 0.01-0.04 N m, viscous 1e-4-5e-4 N m s/rad."""
    rng = np.random.default_rng(seed)
    factors = rng.uniform(0.95, 1.05, 3)
    return replace(PROFILE, ej_scales=tuple(float(s * f) for s, f in
                                            zip(PROFILE.ej_scales, factors)),
                   coulomb_friction_nm=float(rng.uniform(0.01, 0.04)),
                   viscous_friction_nm_s_per_rad=float(rng.uniform(1e-4, 5e-4)))


def truths(profile) -> dict[str, float]:
    out = {f"links.{link.name}.flexural_stiffness_nm2": link.flexural_stiffness_nm2 * s
           for link, s in zip(SPEC.links, profile.ej_scales)}
    out.update({"motor.coulomb_friction_nm": profile.coulomb_friction_nm,
                "motor.viscous_friction_nm_s_per_rad": profile.viscous_friction_nm_s_per_rad,
                "joints.mass_b_kg": SPEC.mass_b_kg, "joints.mass_c_kg": SPEC.mass_c_kg})
    return out


@pytest.mark.slow
@pytest.mark.parametrize("seed", [11, 12])
def test_recovery_on_the_emulator(tmp_path, seed):
    """Four moves of the emulator with a drawn profile, the default parameters: the crank's and
    follower's EJ within 2 % and the Coulomb friction within 10 % of the rig's, each within its
    reported uncertainty (2 s.d.); every other number either fitted within 2 s.d. of the rig's
    or reported as not fitted with the reason (the coupler has no gauge: its EJ can only absorb
    the two models' C1 difference); the calibrated twin's crank and follower modes within
    0.3 % of the emulator's."""
    profile = drawn_profile(seed)
    log = emulator_log(tmp_path / "run.mcap", profile, 8.4)
    prepared = prepare([log], None, DEFAULT_PARAMETERS)
    result = fit(prepared.problem, serial_evaluator())
    _, summary = finish(prepared, result)
    truth = truths(profile)
    estimates = {p["path"]: p for p in summary["parameters"]}
    for path in ("links.crank.flexural_stiffness_nm2", "links.follower.flexural_stiffness_nm2",
                 "motor.coulomb_friction_nm"):
        p = estimates[path]
        assert p["fitted"], p
        error = p["estimate"] - truth[path]
        assert abs(error) <= 2.0 * p["std"], (p, truth[path])
        assert abs(error) <= (0.1 if "motor" in path else 0.02) * truth[path], (p, truth[path])
    for p in summary["parameters"]:
        if not p["fitted"]:
            assert p["not_determined"] and p["estimate"] == p["start"], p
        elif p["path"] in truth and "viscous" not in p["path"]:
            assert abs(p["estimate"] - truth[p["path"]]) <= 2.0 * p["std"], p
    calibrated = prepared.problem.spec_at(result.x)
    twin = compute_modes("erls", calibrated, 0.0, "free", CONFIG.observer.mesh)
    rig = rig_modes(SPEC, profile)
    for link in ("crank", "follower"):
        assert twin.link_frequencies()[link] == pytest.approx(rig.link_frequencies()[link],
                                                              rel=3e-3)


@pytest.mark.slow
def test_viscous_friction_is_read_from_the_crank_angle_not_lent_by_c1():
    """An Exudyn rig whose every other number the twin has (its base spec is the rig's own),
    the issue's friction (Coulomb 0.03 N m, viscous 3e-4 N m s/rad), ``twin commission``'s
    20 s excitation, the friction alone fitted: the viscous friction within 25 % of the rig's
    and within 2 reported s.d.  The cause this guards against: the two engines' crank vibration
    leaves C1 ~2 noise units the twin cannot explain, and counted at its noise that misfit
    pulled b up (+43 % on this rig; the crank angle alone puts it at +3 %).  Each channel is
    now weighted by its own misfit at the optimum, so C1's weight must have dropped."""
    profile = replace(PROFILE, coulomb_friction_nm=0.03, viscous_friction_nm_s_per_rad=3e-4,
                      gauge_noise_per_m=(1.3e-4, 1.3e-4))
    rig = EmulatedRig(SPEC, profile, CONFIG.signals, seed=5)
    frames = unpaced_frames(CONFIG, rig, commissioning_reference(SPEC, 20.0), 20.0)
    log = LoadedLog("<commissioning, unpaced>", tuple(frames), CONFIG,
                    CONFIG.sampling_time_s, 1)
    own = configuration_from_text(rig_spec_text(profile), "<the rig's own spec>")
    prepared = prepare_loaded([log], own, parse_names("coulomb,viscous"))
    result = fit(prepared.problem, serial_evaluator())
    _, summary = finish(prepared, result)
    viscous = {p["name"]: p for p in summary["parameters"]}["viscous"]
    assert viscous["fitted"], viscous
    error = viscous["estimate"] - 3e-4
    assert abs(error) <= 0.25 * 3e-4, viscous
    assert abs(error) <= 2.0 * viscous["std"], viscous
    assert summary["channel_noise_scale"]["c1"] > 1.5, summary["channel_noise_scale"]


@pytest.fixture(scope="module")
def nominal_calibration(tmp_path_factory):
    """The default profile's emulator (the nominal lockstep run, 10 s) and its calibration on
    the default parameters."""
    folder = tmp_path_factory.mktemp("nominal")
    log = emulator_log(folder / "run.mcap", PROFILE, 10.0)
    prepared = prepare([log], None, DEFAULT_PARAMETERS)
    result = fit(prepared.problem, serial_evaluator())
    text, summary = finish(prepared, result)
    return prepared, configuration_from_text(text, "calibrated.toml"), summary


def _rms(frames, configuration) -> np.ndarray:
    watch = LockstepWatch(configuration)
    watch.start(frames[0].sensed, frames[0].applied_torque_nm)
    rows = [watch.frame(f.sensed, f.applied_torque_nm, f.drive_enabled, f.t_s)[0].residual
            for f in frames[1:]]
    return np.sqrt(np.mean(np.array(rows) ** 2, axis=0))


@pytest.mark.slow
def test_the_lockstep_residuals_drop_on_the_calibrated_spec(nominal_calibration):
    """The nominal lockstep run's frames through the lockstep twin: on the calibrated spec the
    residual RMS of C1 and C3 drops, the crank angle's does not grow (it is the encoder's
    whole sectors, mostly quantisation)."""
    prepared, calibrated, _ = nominal_calibration
    frames = prepared.logs[0].frames
    before, after = _rms(frames, prepared.configuration), _rms(frames, calibrated)
    assert after[1] < before[1] and after[2] < before[2], (before, after)
    assert after[0] <= before[0] * 1.05, (before, after)


@pytest.mark.slow
@pytest.mark.parametrize("fault, channel, cause, where, deadline_s", FAULTS)
def test_no_fault_goes_undetected_on_the_calibrated_twin(nominal_calibration, fault, channel,
                                                         cause, where, deadline_s):
    from tests.rig_frames import record
    _, calibrated, _ = nominal_calibration
    frames = record(FAULT_AT_S + 1.5, (f"{fault}@{FAULT_AT_S}",))
    watch = LockstepWatch(calibrated)
    watch.start(frames[0].sensed, frames[0].applied_torque_nm)
    for f in frames[1:]:
        watch.frame(f.sensed, f.applied_torque_nm, f.drive_enabled, f.t_s)
    assert watch.events, "nothing was flagged"
    first = watch.events[0]
    assert (first.cause, first.where) == (cause, where), first
    assert first.channel == channel or first.cause == "load"
    assert FAULT_AT_S - 1e-9 <= first.t <= FAULT_AT_S + deadline_s


@pytest.mark.slow
def test_the_command_on_dask_writes_a_spec_usable_everywhere(tmp_path):
    """``twin calibrate LOG --out DIR --json`` on the embedded cluster: the calibrated spec,
    report and figures; the spec drives ``twin step`` and ``twin run`` (the built-in emulator,
    real time, UDP on loopback) like any spec, and a ``twin run`` log calibrates too."""
    import json

    from cli_process import twin_command
    log = emulator_log(tmp_path / "run.mcap", drawn_profile(13), 6.4)
    out = tmp_path / "calibration"
    done = twin_command("calibrate", str(log), "--out", str(out), "--json", "--workers", "2",
                        timeout_s=900)
    assert done.returncode == 0, done.stderr
    summary = json.loads(done.stdout)
    assert summary["status"] == "completed"
    for name in ("calibrated.toml", "report.json", "summary.json", "figures/rig_vs_twin.png",
                 "figures/rig_vs_twin_zoom.png", "figures/residuals.png"):
        assert (out / name).is_file(), name
    lockstep = summary["lockstep"]
    assert lockstep["after"]["c1_per_m"] < lockstep["before"]["c1_per_m"]
    spec = str(out / "calibrated.toml")
    step = twin_command("step", "--spec", spec, "--json")
    assert step.returncode in (0, 1), step.stderr
    assert json.loads(step.stdout)["status"] == "completed"
    run = twin_command("run", "--spec", spec, "--duration", "2.5", "--json", "--out",
                       str(tmp_path / "run"), timeout_s=240)
    assert run.returncode == 0, run.stderr
    again = twin_command("calibrate", str(tmp_path / "run" / "run.mcap"), "--serial",
                         "--params", "crank_ej,follower_ej,coulomb", "--no-lockstep",
                         "--out", str(tmp_path / "again"), "--json", timeout_s=600)
    assert again.returncode == 0, again.stderr
    assert json.loads(again.stdout)["logs"][0]["segments"] >= 1
