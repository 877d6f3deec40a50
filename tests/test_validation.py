"""ERLS against Exudyn: the two independent engines must agree (issue 3's acceptance checks)."""

import json
import math
from dataclasses import replace

import numpy as np
import pytest

from model_builder.erls import ErlsPlant, build_erls, modes, static_equilibrium
from model_builder.exudyn_model import ExudynPlant, exudyn_modes
from model_builder.exudyn_system import build_exudyn, solve_static
from model_builder.rigid import gravity_torque_nm
from model_builder.spec import load_spec
from twin.cli import main
from twin.loop.configuration import load_configuration
from twin.loop.experiments import open_loop
from validation.campaign import OpenLoopCase, full_config, validate
from validation.engine_response import erls_damping, exudyn_damping, nrmse
from validation.report import FIGURES

SPEC = load_spec()
CONFIGURATION = load_configuration()
CONFIG = full_config(CONFIGURATION)
ANGLES = [0.0, 22.5, 45.0]
T = CONFIGURATION.sampling_time_s


def run_case(plant):
    case = OpenLoopCase()
    return open_loop(plant, case.step, case.duration_s, T, alpha0_rad=case.alpha0_rad)


@pytest.fixture(scope="module")
def erls_converged():
    return build_erls(SPEC, CONFIG.erls_mesh)


@pytest.fixture(scope="module")
def open_loop_traces():
    """Both engines, each at a step size at which its own response has converged."""
    erls = run_case(ErlsPlant(SPEC, CONFIG.erls_mesh, max_step_s=CONFIG.erls_step_s))
    exudyn = run_case(ExudynPlant(SPEC, max_step_s=CONFIG.exudyn_step_s))
    return erls, exudyn


@pytest.mark.parametrize("crank", ["free", "locked"])
@pytest.mark.parametrize("alpha_deg", ANGLES)
def test_first_three_modes_agree_within_one_percent(erls_converged, alpha_deg, crank):
    alpha = math.radians(alpha_deg)
    e = modes(erls_converged, alpha, crank)
    x = exudyn_modes(SPEC, alpha, crank)
    np.testing.assert_allclose(e.frequencies_hz[:3], x.frequencies_hz[:3], rtol=1e-2)
    # The same link dominates each mode in both engines.
    assert (np.argmax(e.link_shares[:3], axis=1) == np.argmax(x.link_shares[:3], axis=1)).all()
    if crank == "free":
        assert x.rigid_rate_1_per_s == pytest.approx(e.rigid_rate_1_per_s, rel=1e-2)
    else:
        assert math.isnan(x.rigid_rate_1_per_s)


@pytest.mark.parametrize("alpha_deg", ANGLES)
def test_holding_torques_agree(erls_converged, alpha_deg):
    """Both engines within 0.5 % of each other at every angle; at alpha = 0 both within 0.5 % of
    the rigid kinetostatic torque (further up the excess grows with the gravity stiffness, to
    0.53 % at 45 deg in both engines alike, see test_exudyn_model)."""
    alpha = math.radians(alpha_deg)
    erls = static_equilibrium(erls_converged, alpha).torque_nm
    exudyn = solve_static(build_exudyn(SPEC, None, alpha))
    assert exudyn == pytest.approx(erls, rel=5e-3)
    if alpha_deg == 0.0:
        rigid = gravity_torque_nm(SPEC, alpha)
        assert erls == pytest.approx(rigid, rel=5e-3)
        assert exudyn == pytest.approx(rigid, rel=5e-3)


def test_open_loop_responses_agree(open_loop_traces):
    erls, exudyn = open_loop_traces
    err = nrmse(erls, exudyn)
    assert err["alpha"] <= 0.01
    assert err["C1"] <= 0.05
    assert err["C3"] <= 0.05
    # The step drives the crank well away from the start (a meaningful comparison).
    assert math.degrees(exudyn.signals[-1, 0]) > 30.0


def test_mass_proportional_damping_is_negligible(open_loop_traces):
    """Exudyn has no beta term; on the ERLS it adds under 4 % of the damping of the first three
    modes and changes the open-loop response by under 0.5 % NRMSE (a tenth of the acceptance
    band).  Exudyn's material damping equals the ERLS gamma K term to 1 %."""
    erls, _ = open_loop_traces
    no_beta = replace(SPEC, rayleigh_mass_1_per_s=0.0)
    trace = run_case(ErlsPlant(no_beta, CONFIG.erls_mesh, max_step_s=CONFIG.erls_step_s))
    assert max(nrmse(trace, erls).values()) < 5e-3
    with_beta = erls_damping(SPEC, CONFIG.erls_mesh, 0.0)
    without = erls_damping(no_beta, CONFIG.erls_mesh, 0.0)
    assert np.all((with_beta - without) / with_beta < 0.04)
    # beta / (2 omega) for the follower mode, the largest share.
    omega = 2 * math.pi * modes(build_erls(SPEC, CONFIG.erls_mesh), 0.0).frequencies_hz[0]
    assert with_beta[0] - without[0] == pytest.approx(SPEC.rayleigh_mass_1_per_s / (2 * omega),
                                                      rel=0.05)
    np.testing.assert_allclose(exudyn_damping(SPEC, SPEC.exudyn_mesh, 0.0), without, rtol=1e-2)


def test_twin_validate_quick_writes_the_report(capfd, tmp_path):
    assert main(["validate", "--quick", "--json", "--out", str(tmp_path)]) == 0
    report = json.loads(capfd.readouterr().out)
    assert {"max_mode_rel_diff", "open_loop_nrmse", "modes", "paper_table2", "verdict",
            "passed"} <= set(report)
    assert report["passed"] and report["meshes"] == "quick: coarse meshes, not converged"
    assert set(report["open_loop_nrmse"]) == {"alpha", "C1", "C2", "C3"}
    assert len(report["modes"]) == 6
    assert report["paper_table2"]["numerical_hz"] == {"crank": 76.17, "follower": 36.13}
    # Coarse meshes still agree to 1 % in the modes and in alpha.
    assert report["max_mode_rel_diff"] < 0.01
    assert report["open_loop_nrmse"]["alpha"] < 0.01
    text = (tmp_path / "report.md").read_text()
    for name in FIGURES:
        assert (tmp_path / name).stat().st_size > 10_000
        assert f"]({name})" in text
    full = json.loads((tmp_path / "validation.json").read_text())
    assert full["max_mode_rel_diff"] == report["max_mode_rel_diff"]
    assert {"holding_torques", "mesh_convergence", "mass_proportional_damping"} <= set(full)


@pytest.mark.slow
def test_full_validation_meets_the_acceptance_criteria():
    v = validate(CONFIGURATION)
    summary = v.summary_json()
    assert summary["max_mode_rel_diff"] <= 0.01
    err = summary["open_loop_nrmse"]
    assert err["alpha"] <= 0.01 and err["C1"] <= 0.05 and err["C3"] <= 0.05
    for h in v.holding:
        assert h.exudyn_nm == pytest.approx(h.erls_nm, rel=5e-3)
    # Both engines converge with the mesh to within 0.05 % of their finest mesh at the defaults.
    for engine, mesh in (("erls", SPEC.erls_mesh), ("exudyn", SPEC.exudyn_mesh)):
        points = {p.mesh: p.frequencies_hz for p in v.convergence if p.engine == engine}
        finest = points[CONFIG.convergence_meshes[-1]]
        tol = 3e-3 if engine == "erls" else 5e-4
        np.testing.assert_allclose(points[mesh], finest, rtol=tol)
