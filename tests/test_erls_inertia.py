"""The ERLS inertia terms against an independent computation from the displacement field.

A material point of an element sits at p = r + A u with A = R(theta)^T N(xi) T(theta), the
element's displacement field rotated with the ERLS link (eqs. (8)-(11)).  Then, exactly,
p'' = r'' + A'' u + 2 A' u' + A u'' and the virtual work of the inertia forces on u is
sum_e int rho A^T p'' dx (eq. (14)).  Its Coriolis part is 2 qdot (int rho A^T dA/dq dx) u',
which is eq. (19)'s 2 M_G u'.  Here dA/dq is taken by central finite differences of A along the
rigid motion, with no use of the model's own J_HAT algebra: a dropped or sign-flipped term of
M_G (e.g. the M J_HAT part, ~1e-3 of the centripetal force at 7.5 rad/s) fails.
"""

import math

import numpy as np
import pytest

from model_builder import beam
from model_builder.erls import build_erls, pack_state
from model_builder.erls.kernels import assemble, system
from model_builder.kinematics import link_angles
from model_builder.spec import load_spec

SPEC = load_spec().without_damping()
MODEL = build_erls(SPEC, (2, 3, 3))
ANGLES = (0.0, math.radians(25.0), math.radians(45.0))


def _field_matrix(theta: float, xi: float, length_m: float) -> np.ndarray:
    """A (2x6): global element DOFs -> global displacement of the point at xi (eqs. 8-11)."""
    c, s = math.cos(theta), math.sin(theta)
    to_local = np.array([[c, s], [-s, c]])
    return to_local.T @ beam.shape_functions(xi, length_m) @ beam.rotation_to_local(theta)


def _coriolis_per_unit_rate(q: float, h: float = 1e-6) -> np.ndarray:
    """sum_e int rho A^T dA/dq dx, assembled on the full elastic DOFs (per unit qdot)."""
    a = MODEL.arrays
    n = MODEL.n_dof
    out = np.zeros((n, n))
    th0, thp, thm = (link_angles(SPEC.geometry, x) for x in (q, q + h, q - h))
    for e, dofs in enumerate(a.elem_dofs):
        link = int(a.elem_link[e])
        le = float(MODEL.element_length_m[e])
        rho = SPEC.links[link].mass_per_length_kg_per_m
        block = np.zeros((6, 6))
        for xi, w in zip(beam.GAUSS_XI, beam.GAUSS_W):
            A = _field_matrix(th0[link], xi, le)
            dA = (_field_matrix(thp[link], xi, le) - _field_matrix(thm[link], xi, le)) / (2 * h)
            block += w * le * rho * A.T @ dA
        for i, di in enumerate(dofs):
            for j, dj in enumerate(dofs):
                if di >= 0 and dj >= 0:
                    out[di, dj] += block[i, j]
    return out


@pytest.mark.parametrize("q", ANGLES)
def test_assembled_coriolis_matrix_is_that_of_the_displacement_field(q):
    MG1 = assemble(MODEL.arrays, q)[2]
    reference = _coriolis_per_unit_rate(q)
    assert np.max(np.abs(MG1 - reference)) < 1e-7 * np.max(np.abs(reference))


@pytest.mark.parametrize("q", ANGLES)
def test_symmetric_part_of_two_mg_is_the_rate_of_the_mass_matrix(q):
    """d/dt (T^T M T) = qdot (2 M_G)_sym: the mass matrix turns with the ERLS (finite
    differences of the assembled M; the lumped masses do not turn)."""
    h = 1e-6
    dM = (assemble(MODEL.arrays, q + h)[0] - assemble(MODEL.arrays, q - h)[0]) / (2 * h)
    MG1 = assemble(MODEL.arrays, q)[2]
    assert np.max(np.abs(MG1 + MG1.T - dM)) < 1e-7 * np.max(np.abs(dM))


@pytest.mark.parametrize("q", ANGLES)
def test_equation_23_carries_twice_the_coriolis_force(q):
    """The right-hand side of eq. (23) at u = 0, no gravity, no damping, qdot = 7.5 rad/s (the
    step experiment's peak rate) and an elastic velocity: its u'-dependent part on the
    independent DOFs is -2 qdot C u' with C from the displacement field."""
    rng = np.random.default_rng(1)
    qd = 7.5
    x = pack_state(MODEL, q, np.zeros(MODEL.n_dof))
    ud_full = rng.normal(scale=1e-2, size=MODEL.n_dof)
    ud_full[MODEL.arrays.dof_zero] = 0.0
    xd = np.append(ud_full[MODEL.independent], qd)
    xd_rigid = np.append(np.zeros(MODEL.n_dof - 1), qd)
    a = MODEL.arrays._replace(gravity=0.0)
    coriolis = system(a, x, xd, 0.0)[1] - system(a, x, xd_rigid, 0.0)[1]
    expected = -2.0 * qd * _coriolis_per_unit_rate(q) @ ud_full
    idx = MODEL.independent
    assert np.max(np.abs(coriolis[:-1] - expected[idx])) < 1e-6 * np.max(np.abs(expected))
    S = assemble(a, q)[4]
    assert coriolis[-1] == pytest.approx(S @ expected, rel=1e-6)
