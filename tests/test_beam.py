"""Beam elements against analytic Euler-Bernoulli frequencies."""

import math

import numpy as np
import pytest
import scipy.linalg

from model_builder import beam

EJ, EA, MU, L = 21.6, 7.2e6, 0.285, 0.632   # the follower bar of Table 1


def bar_frequencies(n_el: int, fixed: list[int]) -> np.ndarray:
    """Bending frequencies (Hz) of a straight bar of n_el elements along x, DOFs `fixed` removed."""
    n = 3 * (n_el + 1)
    M, K = np.zeros((n, n)), np.zeros((n, n))
    le = L / n_el
    for e in range(n_el):
        sl = slice(3 * e, 3 * e + 6)
        M[sl, sl] += beam.mass_matrix(le, MU)
        K[sl, sl] += beam.stiffness_matrix(le, EJ, EA)
    free = [i for i in range(n) if i not in fixed]
    lam = scipy.linalg.eigh(K[np.ix_(free, free)], M[np.ix_(free, free)], eigvals_only=True)
    return np.sqrt(lam) / (2 * math.pi)


def analytic(beta_l: float) -> float:
    return beta_l**2 / (2 * math.pi * L**2) * math.sqrt(EJ / MU)


def test_pinned_pinned_first_two_within_half_percent():
    # pinned at both ends, axial motion held at node 0 only: v = 0 at both ends
    f = bar_frequencies(4, fixed=[0, 1, 3 * 4 + 1])
    exact = [analytic(math.pi), analytic(2 * math.pi)]
    assert f[:2] == pytest.approx(exact, rel=5e-3)


def test_clamped_free_first_two_within_half_percent():
    f = bar_frequencies(4, fixed=[0, 1, 2])
    exact = [analytic(1.8751040687), analytic(4.6940911330)]
    assert f[:2] == pytest.approx(exact, rel=5e-3)


def test_static_tip_deflection_is_exact():
    # P L^3 / 3EJ: cubic Hermite elements are exact for a tip load
    n_el, P = 3, 1.0
    n = 3 * (n_el + 1)
    K = np.zeros((n, n))
    for e in range(n_el):
        K[3 * e:3 * e + 6, 3 * e:3 * e + 6] += beam.stiffness_matrix(L / n_el, EJ, EA)
    f = np.zeros(n)
    f[-2] = P
    u = np.linalg.solve(K[3:, 3:], f[3:])
    assert u[-2] == pytest.approx(P * L**3 / (3 * EJ), rel=1e-12)


def test_mass_matrix_carries_the_bar_mass_and_rotary_inertia():
    m = beam.mass_matrix(L, MU)
    rigid_translation = np.array([0, 1, 0, 0, 1, 0.0])
    rigid_rotation = np.array([0, 0, 1, 0, L, 1.0])   # rotation about node 1
    assert rigid_translation @ m @ rigid_translation == pytest.approx(MU * L, rel=1e-12)
    assert rigid_rotation @ m @ rigid_rotation == pytest.approx(MU * L**3 / 3, rel=1e-12)


def test_rotation_inertia_matrix_carries_the_bar_mass_and_first_moment():
    """G = int rho A N^T J N dx, J the +90 deg rotation: for nodal vectors a, b of two
    displacement fields w_a = N a, w_b = N b, a^T G b = int rho A w_a . (J w_b) dx
    = -int rho A (w_a x w_b)_z dx.  A rigid x-translation against a rigid y-translation
    gives -m (the bar's mass), against a rigid rotation about node 1 (w = (0, x)) -m L / 2
    (its first moment about node 1); a y-translation against that rotation 0 (parallel
    fields), and a field against itself 0 (antisymmetry)."""
    g = beam.rotation_inertia_matrix(L, MU)
    along_x = np.array([1.0, 0, 0, 1.0, 0, 0])
    along_y = np.array([0, 1.0, 0, 0, 1.0, 0])
    about_node_1 = np.array([0, 0, 1.0, 0, L, 1.0])
    assert along_x @ g @ along_y == pytest.approx(-MU * L, rel=1e-12)
    assert along_x @ g @ about_node_1 == pytest.approx(-MU * L**2 / 2, rel=1e-12)
    assert along_y @ g @ about_node_1 == pytest.approx(0.0, abs=1e-15)
    assert np.allclose(g, -g.T, rtol=0, atol=1e-15)
