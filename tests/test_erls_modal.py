"""The modal ERLS twin against the full ERLS it is reduced from, checked as the ERLS is checked
against Exudyn (tests/test_validation.py): modes at 0, 22.5 and 45 deg within 0.5 %, open-loop
NRMSE alpha <= 0.1 %, C1 and C3 <= 3 %, the Table 4 features of the closed-loop step within
1 % -- on the prototype and on a linkage the project was not tuned on."""

import json
import math
import tomllib
from dataclasses import replace

import numpy as np
import pytest

from model_builder.erls import ErlsPlant, build_erls, modes, static_equilibrium, system_matrices
from model_builder.erls_modal import ModalErlsPlant, build_modal, modal_modes
from model_builder.erls_modal.basis import elastic_block
from model_builder.erls_modal.reduction import equation_parts
from model_builder.errors import ArgumentError, PlantStateError, SolverError, SpecError
from model_builder.spec import DEFAULT_SPEC_PATH, spec_from_dict
from twin.cli import main
from twin.loop.configuration import load_configuration
from twin.loop.experiments import TorqueStep, open_loop, run_step
from twin.loop.metrics import step_run_features
from validation.campaign import OpenLoopCase
from validation.engine_response import nrmse

CONFIGURATION = load_configuration()
SPEC = CONFIGURATION.linkage
T = CONFIGURATION.sampling_time_s
# The full ERLS at a step where its own response has converged (its open-loop NRMSE against a
# four times smaller step: C1 0.23 %, alpha 0.005 %): the reference the twin is judged by.
REFERENCE_STEP_S = 6.25e-5
FEATURES = ("overshoot_pct", "settling_time_s", "rise_time_s", "response_time_s")


def stranger_spec():
    """A linkage unlike the prototype: other lengths, pivot, masses, stiffnesses, damping,
    gauges and mesh (it assembles and its ERLS is regular over -10..50 deg)."""
    d = tomllib.loads(DEFAULT_SPEC_PATH.read_text())
    d["name"] = "stranger"
    d["ground"].update(length_m=0.42, pivot_angle_deg=170.0, branch=-1)
    d["links"]["crank"].update(length_m=0.30, mass_kg=0.16, flexural_stiffness_nm2=40.0,
                               axial_stiffness_n=1.1e7)
    d["links"]["coupler"].update(length_m=0.58, mass_kg=0.12, flexural_stiffness_nm2=15.0,
                                 axial_stiffness_n=5.0e6)
    d["links"]["follower"].update(length_m=0.55, mass_kg=0.21, flexural_stiffness_nm2=28.0,
                                  axial_stiffness_n=8.0e6)
    d["joints"].update(mass_b_kg=0.05, mass_c_kg=0.11, inertia_a_kgm2=8e-4, inertia_d_kgm2=3e-5)
    d["damping"].update(mass_proportional_1_per_s=0.05, stiffness_proportional_s=6e-5)
    d["sensors"].update(crank_gauge_fraction=0.3, coupler_gauge_fraction=0.45,
                        follower_gauge_fraction=0.6)
    d["operating_range"].update(alpha_min_deg=-10.0, alpha_max_deg=50.0)
    d["mesh"]["erls_elements"] = [3, 3, 4]
    return spec_from_dict(d, "stranger")


STRANGER = stranger_spec()
LINKAGES = {"prototype": SPEC, "stranger": STRANGER}


@pytest.fixture(scope="module", params=list(LINKAGES))
def linkage(request):
    """(spec, its full ERLS, its modal twin)."""
    spec = LINKAGES[request.param]
    return spec, build_erls(spec), build_modal(spec, None, spec.erls_modal_modes)


def test_the_equation_parts_are_eq23():
    """Mhat and F of (M4) from the parts equal the assembled eq. (23) at any state."""
    model = build_erls(SPEC)
    rng = np.random.default_rng(3)
    x = np.append(1e-3 * rng.normal(size=model.n_dof - 1), 0.4)
    v = np.append(1e-2 * rng.normal(size=model.n_dof - 1), 2.5)
    p = equation_parts(model, x[-1])
    force = (p.gravity + 1.3 * p.torque - v[-1] ** 2 * p.centripetal
             - (v[-1] * p.coriolis + p.damping) @ v[:-1] - p.stiffness @ x[:-1])
    mass, reference = system_matrices(model, x, v, 1.3)
    np.testing.assert_allclose(p.mass, mass, rtol=0, atol=1e-15)
    np.testing.assert_allclose(force, reference, rtol=1e-12, atol=1e-12 * np.abs(reference).max())


def test_the_basis_is_mass_orthonormal_and_holds_the_static_deflection(linkage):
    """At every pose Phi^T M_uu Phi = I (the identity the step's mass relies on); at rest the
    twin is the full ERLS's equilibrium, since gravity's and the torque's static shapes are in
    the basis: the holding torque to 1e-7, the curvatures to 1e-4.  What is left is the linear
    interpolation of the stiffness and of phi_A's row between poses 2 deg apart, O(step^2):
    it moves the equilibrium's ERLS angle, and the torque by that times the gravity stiffness
    (measured 1e-8 and 2e-5 on the curvatures)."""
    spec, full, twin = linkage
    for k in (0, twin.grid.size // 2, twin.grid.size - 1):
        mass = elastic_block(full, twin.grid[k])[0]
        np.testing.assert_allclose(twin.phi[k].T @ mass @ twin.phi[k], np.eye(twin.m),
                                   atol=1e-10)
    lo, hi = spec.alpha_range_rad
    for alpha in (lo, 0.5 * (lo + hi), hi):
        reference = ErlsPlant(spec).reset(alpha)
        plant = ModalErlsPlant(spec, model=twin)
        m = plant.reset(alpha)
        assert plant.holding_torque_nm == pytest.approx(
            static_equilibrium(full, alpha).torque_nm, rel=1e-7)
        assert m.alpha_rad == pytest.approx(alpha, abs=1e-12)
        np.testing.assert_allclose(m.curvatures_per_m, reference.curvatures_per_m, rtol=1e-4)


@pytest.mark.parametrize("crank", ["free", "locked"])
def test_modes_agree_with_the_full_erls_within_half_a_percent(linkage, crank):
    spec, full, twin = linkage
    lo, hi = spec.alpha_range_rad
    for alpha in (lo, 0.5 * (lo + hi), hi) if spec is STRANGER else np.radians([0, 22.5, 45]):
        e, r = modes(full, alpha, crank), modal_modes(twin, alpha, crank)
        np.testing.assert_allclose(r.frequencies_hz[:3], e.frequencies_hz[:3], rtol=5e-3)
        assert (np.argmax(r.link_shares[:3], axis=1) == np.argmax(e.link_shares[:3], axis=1)).all()
        if math.isfinite(e.rigid_rate_1_per_s):
            # the gravity torque is interpolated by cubic Hermite polynomials: its slope, the
            # saddle's stiffness, to O(step^3)
            assert r.rigid_rate_1_per_s == pytest.approx(e.rigid_rate_1_per_s, rel=1e-3)


def test_open_loop_agrees_with_the_full_erls(linkage):
    spec, _, twin = linkage
    case = OpenLoopCase()
    ref = open_loop(ErlsPlant(spec, max_step_s=REFERENCE_STEP_S), case.step, case.duration_s, T,
                    alpha0_rad=case.alpha0_rad)
    run = open_loop(ModalErlsPlant(spec, model=twin), case.step, case.duration_s, T,
                    alpha0_rad=case.alpha0_rad)
    assert ref.status == run.status == "completed"
    err = nrmse(run, ref)
    assert err["alpha"] <= 1e-3
    assert err["C1"] <= 3e-2 and err["C3"] <= 3e-2
    # The torque step drives the crank well away from the start (a meaningful comparison).
    assert math.degrees(ref.signals[-1, 0] - ref.signals[0, 0]) > 30.0


def test_the_closed_loop_step_keeps_the_table4_features_within_one_percent(linkage):
    spec, _, twin = linkage
    configuration = replace(CONFIGURATION, linkage=spec)
    ref = step_run_features(run_step(configuration,
                                     plant=ErlsPlant(spec, max_step_s=REFERENCE_STEP_S)))
    run = run_step(configuration, plant=ModalErlsPlant(spec, model=twin))
    assert run.status == "completed"
    got = step_run_features(run)
    for name in FEATURES:
        assert getattr(got, name) == pytest.approx(getattr(ref, name), rel=1e-2), name


def test_the_compiled_loop_gives_the_python_loops_ticks():
    """The closed-loop step through the compiled loop and through the Python loop (one
    Plant.advance per tick): the same kernels, the same ticks."""
    twin = build_modal(SPEC)
    runs = [run_step(CONFIGURATION, plant=ModalErlsPlant(SPEC, model=twin), compiled=flag)
            for flag in (True, False)]
    assert [len(r.records) for r in runs] == [751, 751]
    for a, b in zip(*(r.records for r in runs)):
        assert a.torque_nm == b.torque_nm
        assert a.plant.alpha_rad == pytest.approx(b.plant.alpha_rad, abs=1e-12)
        assert a.plant.c1_per_m == pytest.approx(b.plant.c1_per_m, abs=1e-12)


def test_the_mode_count_is_a_checked_spec_field():
    builtin = DEFAULT_SPEC_PATH.read_text()
    assert "\nerls_modal_modes = 3\n" in builtin
    text = builtin.replace("\nerls_modal_modes = 3\n", "\nerls_modal_modes = {}\n")
    with pytest.raises(SpecError, match="mesh.erls_modal_modes.*integer >= 1"):
        spec_from_dict(tomllib.loads(text.format(0)))
    assert spec_from_dict(tomllib.loads(text.format(4))).erls_modal_modes == 4
    # a spec that leaves it out takes the built-in spec's, the measured default
    left_out = tomllib.loads(builtin.replace("\nerls_modal_modes = 3\n", "\n"))
    assert spec_from_dict(left_out).erls_modal_modes == 3
    # Modes 5 and 6 of the prototype's 2,3,3 ERLS are 4 % apart: a basis cut between them
    # would jump where they cross; the twin says which count to take.
    with pytest.raises(SpecError, match="keep 6 modes"):
        build_modal(SPEC, None, 5)
    with pytest.raises(ArgumentError, match="n_modes"):
        build_modal(SPEC, (1, 1, 1), 6)


def test_the_plant_reports_misuse_and_leaving_its_range():
    plant = ModalErlsPlant(SPEC)
    with pytest.raises(PlantStateError, match="reset it first"):
        plant.advance(0.0, T)
    plant.reset(0.0)
    with pytest.raises(ArgumentError, match="torque_nm"):
        plant.advance(math.nan, T)
    # A torque far above the holding torque drives the crank out of the grid's range.
    lo, hi = (math.degrees(v) for v in plant.model.q_range_rad)
    with pytest.raises(SolverError, match=rf"left the range .*\[{lo:.1f}, {hi:.1f}\] deg"):
        for _ in range(1000):
            plant.advance(plant.holding_torque_nm + 2.0, T)
    assert plant.status == "failed"
    assert 0.0 < plant.t_s < 2.0
    with pytest.raises(PlantStateError, match="failed"):
        plant.advance(0.0, T)


def test_twin_modes_and_step_take_the_modal_model(capfd):
    assert main(["modes", "--model", "erls-modal", "--alpha", "22.5", "--json"]) == 0
    report = json.loads(capfd.readouterr().out)
    assert report["model"] == "erls-modal"
    full = modes(build_erls(SPEC), math.radians(22.5)).frequencies_hz[:3]
    np.testing.assert_allclose(report["frequencies_hz"][:3], full, rtol=5e-3)
    assert main(["step", "--model", "erls-modal", "--json"]) == 0
    summary = json.loads(capfd.readouterr().out)
    assert summary["status"] == "completed" and summary["engine"] == "erls-modal"
    assert summary["overshoot_pct"] == pytest.approx(13.42, rel=1e-2)


def test_a_run_of_the_other_torque_step_stays_close():
    """A second open-loop programme (the torque step 0.1 s later, half as large): the twin's
    alpha stays within 0.1 % NRMSE of the full ERLS (its figures are not tuned on one case)."""
    step = TorqueStep(0.15, 0.2)
    ref = open_loop(ErlsPlant(SPEC, max_step_s=REFERENCE_STEP_S), step, 0.6, T)
    run = open_loop(ModalErlsPlant(SPEC), step, 0.6, T)
    err = nrmse(run, ref)
    assert err["alpha"] <= 1e-3 and err["C1"] <= 3e-2 and err["C3"] <= 3e-2
