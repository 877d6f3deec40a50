"""Rigid four-bar kinematics: sensitivity coefficients against finite differences, K S = 0."""

import math

import numpy as np
import pytest

from model_builder.erls import build_erls
from model_builder.erls.kernels import assemble
from model_builder.kinematics import point_sensitivity, pose
from model_builder.rigid import gravity_torque_nm
from model_builder.spec import load_spec

SPEC = load_spec()
RNG = np.random.default_rng(2003)
ANGLES = RNG.uniform(math.radians(-30), math.radians(120), 6)


def test_loop_closes_with_the_given_lengths():
    geom = SPEC.geometry
    for q in ANGLES:
        p = pose(geom, q)
        assert np.linalg.norm(p.b_m - p.a_m) == pytest.approx(geom.crank_m, rel=1e-12)
        assert np.linalg.norm(p.c_m - p.b_m) == pytest.approx(geom.coupler_m, rel=1e-12)
        assert np.linalg.norm(p.c_m - p.d_m) == pytest.approx(geom.follower_m, rel=1e-12)


@pytest.mark.parametrize("link, s", [(0, 0.4), (0, 1.0), (1, 0.5), (1, 1.0), (2, 0.3)])
def test_sensitivity_matches_finite_difference_of_positions(link, s):
    h = 1e-6
    for q in ANGLES:
        r, S, dS = point_sensitivity(SPEC.geometry, q, link, s)
        rp, Sp, _ = point_sensitivity(SPEC.geometry, q + h, link, s)
        rm, Sm, _ = point_sensitivity(SPEC.geometry, q - h, link, s)
        assert S == pytest.approx((rp - rm) / (2 * h), abs=1e-8)
        assert dS == pytest.approx((Sp - Sm) / (2 * h), abs=1e-7)


def test_rigid_motion_strains_nothing():
    # K S = 0: the ERLS velocity field is a rigid motion of every element (eqs. 3, 17)
    model = build_erls(SPEC, (2, 3, 3))
    for q in ANGLES:
        M, K, MG1, fg, S, dS = assemble(model.arrays, q)
        assert np.max(np.abs(K @ S)) < 1e-12 * np.max(np.abs(K)) * np.max(np.abs(S))


def test_gravity_torque_is_the_derivative_of_the_potential():
    # tau_g = dV/dalpha with V the rigid potential, checked against a finite difference
    def potential(q):
        p = pose(SPEC.geometry, q)
        g = SPEC.gravity_m_per_s2
        y = {"crank": p.b_m[1] / 2, "coupler": (p.b_m[1] + p.c_m[1]) / 2,
             "follower": (p.d_m[1] + p.c_m[1]) / 2}
        return g * (sum(lk.mass_kg * y[lk.name] for lk in SPEC.links)
                    + SPEC.mass_b_kg * p.b_m[1] + SPEC.mass_c_kg * p.c_m[1])
    h = 1e-6
    for q in ANGLES:
        fd = (potential(q + h) - potential(q - h)) / (2 * h)
        assert gravity_torque_nm(SPEC, q) == pytest.approx(fd, rel=1e-7)
