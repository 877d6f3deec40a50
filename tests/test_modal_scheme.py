"""The modal twin's six-stage Runge-Kutta scheme (eq. (M11) of docs/architecture.md): its
order conditions and stability polynomial, its order on the twin's own equations, the split it
makes at 2 ms, and its agreement with the classical RK4 at 1 ms (the reference option)."""

import math

import numpy as np
import pytest

from model_builder.erls_modal import ModalErlsPlant, build_modal
from model_builder.erls_modal.basis import pose_bases, pose_grid
from model_builder.erls_modal.kernels import (N_MODAL_OUT, RK64_A, RK64_B, S_MAX_STEP,
                                              modal_tick)
from model_builder.erls_modal.model import SCHEMES
from model_builder.erls_modal.statics import static_equilibrium, work_array
from model_builder.errors import ArgumentError
from twin.loop.configuration import load_configuration
from twin.loop.experiments import open_loop
from validation.campaign import OpenLoopCase
from validation.engine_response import nrmse

CONFIGURATION = load_configuration()
SPEC = CONFIGURATION.linkage
T = CONFIGURATION.sampling_time_s


def tableau():
    """(A, b, c) of the six-stage scheme, A square."""
    A = np.zeros((6, 6))
    A[:, :5] = RK64_A
    return A, RK64_B, A.sum(axis=1)


def stability(z):
    """The scheme's stability function R(z) = 1 + z b^T (I - z A)^-1 e (A nilpotent: a
    polynomial of degree 6)."""
    A, b, _ = tableau()
    return 1.0 + z * sum(b @ np.linalg.matrix_power(z * A, k) @ np.ones(6) for k in range(6))


def test_the_tableau_meets_the_order_four_conditions():
    """The eight conditions of order 4 (Butcher's rooted trees up to four nodes), to rounding:
    order 4 on any smooth system, not only on linear ones."""
    A, b, c = tableau()
    Ac = A @ c
    conditions = [(b.sum(), 1.0), (b @ c, 1 / 2), (b @ c**2, 1 / 3), (b @ Ac, 1 / 6),
                  (b @ c**3, 1 / 4), (b @ (c * Ac), 1 / 8), (b @ (A @ c**2), 1 / 12),
                  (b @ (A @ Ac), 1 / 24)]
    for got, want in conditions:
        assert got == pytest.approx(want, abs=1e-14)
    # explicit, consistent, the nodes inside the step
    assert np.all(np.triu(A) == 0.0) and np.all((c >= 0.0) & (c <= 1.0))


def test_the_stability_interval_holds_the_stiff_static_shape_at_2_ms():
    """Undamped oscillations are stable up to w h = 4.61 (the chosen z^5, z^6 coefficients;
    classical RK4: 2 sqrt 2); the slow block is kept below the scheme's limit 4.0, and the
    prototype's stiffest slow shape (247-282 Hz) sits at w h = 3.5 at 2 ms."""
    A, b, c = tableau()
    # the solved-for coefficients, to the solver's tolerance
    assert b @ A @ A @ A @ c == pytest.approx(0.0061, abs=1e-10)
    assert b @ A @ A @ A @ A @ c == pytest.approx(0.000975, abs=1e-10)
    y = np.linspace(1e-3, 4.6, 4601)
    assert np.all(np.abs([stability(1j * v) for v in y]) <= 1.0 + 1e-12)
    assert abs(stability(4.7j)) > 1.0
    # with the stiff shape's Rayleigh damping (zeta 4 %) to w h = 4.5 (4.57 measured)
    zeta = 0.04
    assert np.all(np.abs([stability(v * (-zeta + 1j * math.sqrt(1 - zeta**2)))
                          for v in y[y <= 4.5]]) <= 1.0)
    rk = SCHEMES["rk6-4"]
    erls = build_modal(SPEC).erls
    grid = pose_grid(erls, math.radians(30.0), math.radians(2.0))
    *_, n_slow, top_hz = pose_bases(erls, grid, SPEC.erls_modal_modes,
                                    rk.limit / (2 * math.pi * rk.default_step_s))
    assert 2 * math.pi * top_hz * rk.default_step_s < rk.limit


def test_at_2_ms_it_integrates_the_same_coordinates_as_rk4_at_1_ms():
    """The scheme's longer stability interval keeps the slow block RK4 has at 1 ms: one step
    per 2 ms tick, no shape more left to follow statically."""
    six = build_modal(SPEC, scheme="rk6-4")
    four = build_modal(SPEC, scheme="rk4")
    assert (six.max_step_s, four.max_step_s) == (2e-3, 1e-3)
    assert six.n_slow == four.n_slow == six.m - 1
    np.testing.assert_array_equal(six.rows, four.rows)


def test_its_error_falls_with_the_fourth_power_of_the_step():
    """The open-loop torque step on the twin's own equations at h, h/2 against h/8 (the same
    slow block): an order-4 scheme divides the error by 16 per halving (measured 14-17 within
    the asymptotic range; 2nd order would give 4, 3rd 8)."""
    twin = build_modal(SPEC)
    settings = twin.settings()
    case = OpenLoopCase()
    n = int(round(0.3 / T))

    def final_state(h):
        s = settings.copy()
        s[S_MAX_STEP] = h
        st = np.zeros((2, twin.n_slow + 1))
        eq = static_equilibrium(twin.rows, s, case.alpha0_rad)
        st[0] = eq.x
        work, out = work_array(s), np.zeros(N_MODAL_OUT)
        for k in range(n):
            modal_tick(twin.rows, s, st, work, out, eq.torque_nm + case.step(k * T), T)
            assert out[0] == 1.0
        return st.copy()

    ref = final_state(2e-3 / 16)
    errors = [np.max(np.abs(final_state(h) - ref)) for h in (2e-3, 1e-3, 5e-4)]
    ratios = [errors[0] / errors[1], errors[1] / errors[2]]
    assert all(12.0 < r < 20.0 for r in ratios), ratios


def test_it_agrees_with_the_reference_rk4_within_half_the_twins_tolerance():
    """The six-stage scheme at 2 ms and the classical RK4 at 1 ms integrate the same model:
    their open-loop runs differ by at most half the twin's tolerance against the full ERLS
    (alpha 0.1 %, C1, C3 3 %), leaving the other half to the reduction (0.2-0.3 % on the
    gauges).  Measured: alpha 0.004 %, C1 1.2 %, C3 0.27 % -- C1, the crank's gauge, carries
    the crank mode, whose phase error per step is -0.11 % at 2 ms (RK4 at 1 ms: -0.03 %)."""
    case = OpenLoopCase()
    runs = [open_loop(ModalErlsPlant(SPEC, scheme=s, link_points=False), case.step,
                      case.duration_s, T, alpha0_rad=case.alpha0_rad) for s in ("rk6-4", "rk4")]
    assert all(r.status == "completed" for r in runs)
    err = nrmse(*runs)
    assert err["alpha"] < 5e-4 and err["C1"] < 1.5e-2 and err["C3"] < 1.5e-2, err


def test_an_unknown_scheme_is_refused_by_name():
    with pytest.raises(ArgumentError, match="scheme"):
        build_modal(SPEC, scheme="rk5")
