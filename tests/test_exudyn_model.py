"""The Exudyn reference model on its own: analytic beams, statics, the Plant protocol, the CLI."""

import csv
import json
import math
from dataclasses import replace

import exudyn as exu
import exudyn.itemInterface as eii
import numpy as np
import pytest

from model_builder.erls import ErlsPlant
from model_builder.errors import ArgumentError, PlantStateError
from model_builder.exudyn_model import DEFAULT_STEP_S, ExudynPlant, exudyn_modes
from model_builder.exudyn_system import (add_hub, add_link, build_exudyn, linearize, quiet,
                                         read_sensors, simulation_settings, solve_static)
from model_builder.rigid import gravity_torque_nm
from model_builder.modal import solve_modes
from model_builder.plant import Plant
from model_builder.spec import load_spec
from twin.cli import main

SPEC = load_spec()
G = SPEC.gravity_m_per_s2
# Euler-Bernoulli eigenvalues beta_n L: pinned-pinned n pi; clamped-free 1.8751, 4.6941.
CLAMPED_FREE = (1.875104068711961, 4.694091132974175)


def euler_bernoulli_hz(beta_l, link):
    """f = (beta L)^2 / (2 pi L^2) sqrt(EJ / rho A)."""
    return (beta_l ** 2 / (2 * math.pi * link.length_m ** 2)
            * math.sqrt(link.flexural_stiffness_nm2 / link.mass_per_length_kg_per_m))


def _bar(link, n_el, gravity):
    """A horizontal bar of ``link`` along +x from the origin in a fresh system."""
    sc = exu.SystemContainer()
    mbs = sc.AddSystem()
    ground = mbs.AddObject(eii.ObjectGround())
    nodes, elements = add_link(mbs, link, np.zeros(2), np.array([link.length_m, 0.0]), n_el,
                               0.0, [0.0, -gravity, 0.0])
    return sc, mbs, ground, nodes, elements


def _static(mbs):
    with quiet():
        assert mbs.SolveStatic(simulation_settings())
    state = mbs.systemData.GetSystemState(configuration=exu.ConfigurationType.Current)
    mbs.systemData.SetSystemState(state, configuration=exu.ConfigurationType.Initial)


def test_linearize_keeps_the_constraint_force_stiffness():
    """A rigid pendulum (mass m, inertia J about its centre, pivot at distance L) on a weak
    torsional spring k, at rest hanging down: omega^2 = (m g L + k) / (J + m L^2).  The m g L
    part comes from the pivot reaction acting through the nonlinear constraint, the term that
    Exudyn's own ComputeODE2Eigenvalues leaves out (it finds k / (J + m L^2))."""
    m, inertia, arm, k = 0.8, 0.01, 0.3, 0.05
    sc = exu.SystemContainer()
    mbs = sc.AddSystem()
    ground = mbs.AddObject(eii.ObjectGround())
    node = mbs.AddNode(eii.NodeRigidBody2D(referenceCoordinates=[0.0, -arm, 0.0]))
    body = mbs.AddObject(eii.ObjectRigidBody2D(nodeNumber=node, mass=m, inertia=inertia))
    mbs.AddObject(eii.ObjectJointRevolute2D(markerNumbers=[
        mbs.AddMarker(eii.MarkerBodyPosition(bodyNumber=ground)),
        mbs.AddMarker(eii.MarkerBodyPosition(bodyNumber=body, localPosition=[0.0, arm, 0.0]))]))
    ground_node = mbs.AddNode(eii.NodePointGround())
    mbs.AddObject(eii.ObjectConnectorCoordinateSpringDamper(stiffness=k, markerNumbers=[
        mbs.AddMarker(eii.MarkerNodeCoordinate(nodeNumber=ground_node, coordinate=0)),
        mbs.AddMarker(eii.MarkerNodeCoordinate(nodeNumber=node, coordinate=2))]))
    mbs.AddLoad(eii.LoadMassProportional(
        markerNumber=mbs.AddMarker(eii.MarkerBodyMass(bodyNumber=body)), loadVector=[0, -G, 0]))
    with quiet():
        mbs.Assemble()
    _static(mbs)
    with quiet():
        exudyn_omega2 = mbs.ComputeODE2Eigenvalues()[0][0]
    reduced_inertia = inertia + m * arm ** 2
    assert exudyn_omega2 == pytest.approx(k / reduced_inertia, rel=1e-6)
    mass, _, stiffness, basis = linearize(mbs)
    assert basis.shape[1] == 1
    assert stiffness[0, 0] / mass[0, 0] == pytest.approx((m * G * arm + k) / reduced_inertia,
                                                         rel=1e-6)


def test_pinned_pinned_bar_matches_euler_bernoulli():
    """The follower alone, pinned at both ends, on the default element size: f1, f2 within 0.2 %."""
    link = SPEC.follower
    sc, mbs, ground, nodes, _ = _bar(link, SPEC.exudyn_mesh[2], 0.0)
    for node, x in ((nodes[0], 0.0), (nodes[-1], link.length_m)):
        mbs.AddObject(eii.ObjectJointRevolute2D(markerNumbers=[
            mbs.AddMarker(eii.MarkerBodyPosition(bodyNumber=ground, localPosition=[x, 0, 0])),
            mbs.AddMarker(eii.MarkerNodePosition(nodeNumber=node))]))
    with quiet():
        mbs.Assemble()
    mass, _, stiffness, _ = linearize(mbs)
    freqs = solve_modes(mass, stiffness)[0]
    for n in (1, 2):
        assert freqs[n - 1] == pytest.approx(euler_bernoulli_hz(n * math.pi, link), rel=2e-3)


def test_cantilever_in_a_locked_hub_matches_beam_theory():
    """The crank clamped into a locked hub (the hub-clamp and lock the linkage uses): under its
    weight the tip sags q L^4 / 8EJ and the curvature is -q (L - x)^2 / 2EJ (negative: it bends
    towards -y, its clockwise side); the first two frequencies are the clamped-free ones."""
    link = SPEC.crank
    n_el = SPEC.exudyn_mesh[0]
    sc, mbs, ground, nodes, elements = _bar(link, n_el, G)
    hub = add_hub(mbs, ground, np.zeros(2), 0.0, SPEC.inertia_a_kgm2, nodes[0])
    ground_node = mbs.AddNode(eii.NodePointGround())
    mbs.AddObject(eii.ObjectConnectorCoordinate(markerNumbers=[
        mbs.AddMarker(eii.MarkerNodeCoordinate(nodeNumber=ground_node, coordinate=0)),
        mbs.AddMarker(eii.MarkerNodeCoordinate(nodeNumber=hub, coordinate=2))]))
    with quiet():
        mbs.Assemble()
    _static(mbs)
    q = link.mass_per_length_kg_per_m * G
    ej = link.flexural_stiffness_nm2
    sag = -mbs.GetNodeOutput(nodes[-1], exu.OutputVariableType.Displacement)[1]
    assert sag == pytest.approx(q * link.length_m ** 4 / (8 * ej), rel=1e-3)
    le = link.length_m / n_el
    x = 0.4 * link.length_m
    e = int(x // le)
    kappa = mbs.GetObjectOutputBody(elements[e], exu.OutputVariableType.CurvatureLocal,
                                    localPosition=[x - e * le, 0, 0])
    assert kappa == pytest.approx(-q * (link.length_m - x) ** 2 / (2 * ej), rel=1e-2)
    mass, _, stiffness, _ = linearize(mbs)
    freqs = solve_modes(mass, stiffness)[0]
    for k, beta_l in enumerate(CLAMPED_FREE):
        assert freqs[k] == pytest.approx(euler_bernoulli_hz(beta_l, link), rel=2e-3)


def test_static_curvatures_match_the_erls_signs_and_values():
    """Same mesh in both engines (same cubic interpolation): gauge curvatures within 1 %; the
    gravity sags give C1 < 0, C2 < 0, C3 > 0 at alpha = 0 in both."""
    mesh = SPEC.exudyn_mesh
    lk = build_exudyn(SPEC, mesh, 0.0)
    solve_static(lk)
    c_exudyn = read_sensors(lk)[1]
    c_erls = np.array(ErlsPlant(SPEC, mesh).reset(0.0).curvatures_per_m)
    assert np.all(np.sign(c_exudyn) == [-1, -1, 1])
    assert c_exudyn == pytest.approx(c_erls, rel=1e-2)


def _bending_scaled(factor):
    return replace(SPEC, **{lk.name: replace(lk, flexural_stiffness_nm2=factor
                                             * lk.flexural_stiffness_nm2) for lk in SPEC.links})


@pytest.mark.parametrize("alpha_deg", [0.0, 22.5, 45.0])
def test_holding_torque_tends_to_the_kinetostatic_torque_as_the_links_stiffen(alpha_deg):
    """Rigid limit (EJ x 1e4; EA is rigid already): the holding torque is the kinetostatic one
    to 1e-5.  With the real stiffness it is 0.06-0.5 % above it, and that excess is a compliance
    effect (the links' deflection moves the weights): it scales as 1/EJ to within 5 %."""
    alpha = math.radians(alpha_deg)
    rigid = gravity_torque_nm(SPEC, alpha)
    assert solve_static(build_exudyn(_bending_scaled(1e4), None, alpha)) == pytest.approx(
        rigid, rel=1e-5)
    excess = solve_static(build_exudyn(SPEC, None, alpha)) - rigid
    excess_stiffer = solve_static(build_exudyn(_bending_scaled(10.0), None, alpha)) - rigid
    assert 1e-4 * rigid < excess < 1e-2 * rigid
    assert excess_stiffer / excess == pytest.approx(0.1, rel=0.05)


def test_released_equilibrium_stays_at_rest():
    plant = ExudynPlant(SPEC)
    m0 = plant.reset(0.0)
    for _ in range(25):
        m = plant.advance(plant.holding_torque_nm, 2e-3)
    assert m.t_s == pytest.approx(0.05)
    assert abs(m.alpha_rad) < 1e-8
    assert m.c1_per_m == pytest.approx(m0.c1_per_m, rel=1e-6)


def test_plant_protocol_counters_and_state_errors():
    plant = ExudynPlant(SPEC, (2, 3, 3))
    assert isinstance(plant, Plant)
    with pytest.raises(PlantStateError, match="reset it first"):
        plant.advance(0.0, 2e-3)
    m = plant.reset(math.radians(10.0))
    assert m.alpha_rad == pytest.approx(math.radians(10.0), abs=1e-12)
    assert [p.shape for p in m.link_points_m] == [(3, 2), (4, 2), (4, 2)]
    plant.advance(plant.holding_torque_nm, 2e-3)
    assert plant.n_steps == round(2e-3 / DEFAULT_STEP_S)
    m = plant.advance(plant.holding_torque_nm, 0.3e-3)     # not a multiple of the step
    assert m.t_s == pytest.approx(2.3e-3)
    with pytest.raises(ArgumentError, match="dt_s"):
        plant.advance(0.0, 0.0)
    for mesh in ((0, 3, 3), (2, 3), (2.5, 3, 3)):
        with pytest.raises(ArgumentError, match="mesh"):
            ExudynPlant(SPEC, mesh)
    plant.reset(0.0)
    assert plant.t_s == 0.0 and plant.n_steps == 0


def test_modes_classify_links_like_erls_on_a_branch_the_spec_rejects():
    """D below A on branch +1 (refused by the spec loader for its ERLS singularity inside 0-45
    deg, regular at alpha = 0): both engines still agree to 1 % there."""
    from model_builder.erls import build_erls, modes
    spec = replace(SPEC, ground_angle_rad=-math.pi / 2, branch=1)
    x = exudyn_modes(spec, 0.0, "free")
    e = modes(build_erls(spec, (12, 16, 16)), 0.0, "free")
    np.testing.assert_allclose(x.frequencies_hz[:3], e.frequencies_hz[:3], rtol=1e-2)
    assert x.link_frequencies().keys() == e.link_frequencies().keys()
    for name, f in x.link_frequencies().items():
        assert f == pytest.approx(e.link_frequencies()[name], rel=1e-2)


def test_cli_modes_and_simulate_json_match_the_erls_layout(capfd, tmp_path):
    """stdout carries one JSON object (checked at the file-descriptor level, where Exudyn's own
    console output would land), with the same keys for both engines."""
    reports = {}
    for model in ("erls", "exudyn"):
        assert main(["modes", "--model", model, "--json"]) == 0
        reports[model] = json.loads(capfd.readouterr().out)
    assert reports["exudyn"].keys() == reports["erls"].keys()
    assert reports["exudyn"]["model"] == "exudyn"
    assert reports["exudyn"]["links"].keys() == reports["erls"]["links"].keys()
    assert main(["simulate", "--model", "exudyn", "--duration", "0.02", "--json",
                 "--out", str(tmp_path)]) == 0
    report = json.loads(capfd.readouterr().out)
    assert report["t_end"] == pytest.approx(0.02)
    assert report["steps"] == round(0.02 / DEFAULT_STEP_S)
    assert abs(report["alpha_end_rad"]) < 1e-9
    with (tmp_path / "simulate.csv").open() as fh:
        assert len(list(csv.reader(fh))) == 1 + 1 + 10
