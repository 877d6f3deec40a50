"""ERLS model of the four-bar against physics: rigid limit, energy balance, statics, modes."""

import json
import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from model_builder.erls import ErlsPlant, build_erls, modes, static_equilibrium
from model_builder.erls.statics import linearized
from model_builder.erls.stepper import A_RATE
from model_builder.rigid import gravity_torque_nm
from model_builder.spec import load_spec
from twin.cli import main
from twin.loop.experiments import RockingTorque
from validation.paper import TABLE2_NUMERICAL_HZ

SPEC = load_spec()
TICK = 2e-3


class RigidFourBar:
    """Independent rigid model: Lagrange's equation J(a) a'' + J'(a) a'^2 / 2 + V'(a) = tau.

    Same mass distribution as Table 1 (uniform bars, lumped masses at B and C, inertias at A
    and D); positions by circle intersection, velocity ratios by central differences.
    """

    def __init__(self, spec):
        self.s = spec
        self.d = np.array(spec.pivot_d_m)

    def joints(self, a):
        s = self.s
        b = s.crank.length_m * np.array([math.cos(a), math.sin(a)])
        bd = self.d - b
        dist = np.linalg.norm(bd)
        l2, l3 = s.coupler.length_m, s.follower.length_m
        along = (l2**2 - l3**2 + dist**2) / (2 * dist)
        e = bd / dist
        left = np.array([-e[1], e[0]])      # branch +1: C on the left of B->D
        c = b + along * e + s.branch * math.sqrt(l2**2 - along**2) * left
        return b, c

    def _points(self, a):
        b, c = self.joints(a)
        return np.concatenate([b / 2, (b + c) / 2, (self.d + c) / 2, b, c])

    def _angles(self, a):
        b, c = self.joints(a)
        return np.array([math.atan2(*(c - b)[::-1]), math.atan2(*(c - self.d)[::-1])])

    def inertia(self, a, h=1e-5):
        s = self.s
        v = (self._points(a + h) - self._points(a - h)) / (2 * h)
        w = (self._angles(a + h) - self._angles(a - h)) / (2 * h)
        sq = (v.reshape(5, 2) ** 2).sum(axis=1)
        m1, m2, m3 = (lk.mass_kg for lk in s.links)
        l1, l2, l3 = (lk.length_m for lk in s.links)
        return (s.inertia_a_kgm2 + m1 * l1**2 / 3 + m2 * (sq[1] + l2**2 / 12 * w[0] ** 2)
                + m3 * (sq[2] + l3**2 / 12 * w[1] ** 2) + s.inertia_d_kgm2 * w[1] ** 2
                + s.mass_b_kg * sq[3] + s.mass_c_kg * sq[4])

    def potential(self, a):
        y = self._points(a)[1::2]
        masses = [lk.mass_kg for lk in self.s.links] + [self.s.mass_b_kg, self.s.mass_c_kg]
        return self.s.gravity_m_per_s2 * float(np.dot(masses, y))

    def holding_torque(self, a, h=1e-3):
        return (self.potential(a + h) - self.potential(a - h)) / (2 * h)

    def rhs(self, t, z, torque):
        a, ad = z
        h = 1e-3
        dj = (self.inertia(a + h) - self.inertia(a - h)) / (2 * h)
        return [ad, (torque - 0.5 * dj * ad**2 - self.holding_torque(a)) / self.inertia(a)]


def test_rigid_link_limit_matches_lagrange_model():
    stiff = SPEC.with_stiffness_scaled(1e4)
    plant = ErlsPlant(stiff)
    plant.reset(0.0)
    torque = plant.holding_torque_nm + 0.3
    t = np.arange(1, 251) * TICK
    alpha = np.array([plant.advance(torque, TICK).alpha_rad for _ in t])
    rigid = RigidFourBar(SPEC)
    ref = solve_ivp(rigid.rhs, (0, t[-1]), [0.0, 0.0], args=(rigid.holding_torque(0.0) + 0.3,),
                    t_eval=t, method="DOP853", rtol=1e-8, atol=1e-10).y[0]
    assert abs(ref[-1]) > 0.5                        # a large motion, not a wiggle
    assert np.max(np.abs(alpha - ref)) < 5e-3 * np.max(np.abs(ref))


@pytest.mark.parametrize("mesh", [(1, 2, 2), (2, 3, 3)])
@pytest.mark.parametrize("alpha_deg", [0.0, 30.0])
def test_holding_torque_is_the_rigid_kinetostatic_torque_at_q(mesh, alpha_deg):
    """Eq. (22) at rest: tau = -S^T f_g / S_A is the rigid kinetostatic torque at the ERLS
    angle q *exactly* (the shape functions carry rigid motion exactly, the lumped masses sit
    at the joints): equal to round-off, against model_builder.rigid's weights (link masses
    at mid-length, bearings at B and C), which know no element.  The measured angle differs:
    alpha = q + phi_A, the crank's elastic rotation at A (-0.39 deg at alpha = 0)."""
    st = static_equilibrium(build_erls(SPEC, mesh), math.radians(alpha_deg))
    assert st.alpha_rad == pytest.approx(math.radians(alpha_deg), abs=1e-12)
    assert st.torque_nm == pytest.approx(gravity_torque_nm(SPEC, st.q_rad), rel=1e-12)
    assert 0.2 < math.degrees(st.alpha_rad - st.q_rad) < 0.6      # phi_A > 0: gravity sags it


def _energy_gap(max_step_s: float, n_ticks: int = 500) -> float:
    """Largest |motor work - energy change| over a rocking run without damping, relative to
    the largest energy change."""
    plant = ErlsPlant(SPEC.without_damping(), max_step_s=max_step_s)
    plant.reset(0.0)
    rocking = RockingTorque(0.2, 2.0, modes(plant.model, 0.0).rigid_rate_1_per_s)
    hold = plant.holding_torque_nm
    e0 = sum(plant.energies())
    alpha_prev, work = 0.0, 0.0
    gap, change = [], []
    for k in range(n_ticks):
        tau = hold + rocking(k * TICK)
        m = plant.advance(tau, TICK)
        work += tau * (m.alpha_rad - alpha_prev)     # exact for a zero-order-hold torque
        alpha_prev = m.alpha_rad
        de = sum(plant.energies()) - e0
        gap.append(work - de)
        change.append(de)
    assert abs(math.degrees(alpha_prev)) < 10                    # it rocked, did not run off
    return float(np.max(np.abs(gap)) / np.max(np.abs(change)))


def test_energy_balance_without_damping_closes_as_the_step_shrinks():
    """Without damping the motor's work is the change of kinetic + gravity + strain energy.
    What is left is the time integration's: it halves with the step (measured 9.0e-4,
    4.7e-4, 2.5e-4 of the energy change at 0.25, 0.125, 0.0625 ms; the same at rho_inf = 1,
    so not the algorithmic damping), and extrapolates (Richardson, first order) to 3e-5 at
    h -> 0.  A model whose energy and equations disagree (a mass in one and not in the
    other: the lumped mass at C set to B's leaves 2.2e-3 at 0.25 ms) keeps a gap that does
    not shrink, so the extrapolated gap must stay below 1e-4."""
    coarse, fine = _energy_gap(2.5e-4), _energy_gap(1.25e-4)
    assert coarse < 1.2e-3
    assert fine < 0.6 * coarse                               # first order in the step
    assert 2.0 * fine - coarse < 1e-4                        # nothing left at h -> 0


def test_modes_converge_from_the_paper_mesh():
    paper = modes(build_erls(SPEC, (1, 2, 2)), 0.0).frequencies_hz[:2]
    fine = modes(build_erls(SPEC, (4, 8, 8)), 0.0).frequencies_hz[:2]
    assert np.all(np.abs(paper / fine - 1) < 2e-2)


def test_twin_modes_json_reproduces_table2(capsys):
    assert main(["modes", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["model"] == "erls" and out["crank"] == "free" and out["alpha_deg"] == 0
    assert out["frequencies_hz"] == sorted(out["frequencies_hz"])
    assert out["links"]["crank"] == pytest.approx(TABLE2_NUMERICAL_HZ["crank"], rel=1.5e-2)
    assert out["links"]["follower"] == pytest.approx(TABLE2_NUMERICAL_HZ["follower"], rel=1.5e-2)


def test_one_element_crank_is_stiff():
    # Table 2's crank mode from the paper's 1/2/2 mesh: the single cubic crank element
    # over-estimates it (FE meshes converge from above); it must lie above the converged value.
    coarse = modes(build_erls(SPEC, (1, 2, 2)), 0.0).link_frequencies()["crank"]
    fine = modes(build_erls(SPEC, (8, 16, 16)), 0.0).link_frequencies()["crank"]
    assert fine < coarse < 1.03 * fine


def test_trajectory_does_not_depend_on_how_it_is_cut_into_ticks():
    # Same ODE, same step size: advancing 2 ms per call or one 0.25 ms step per call must give
    # the same answer to the Newton tolerance.  A fine mesh (stiff axial modes up to ~100 kHz)
    # is where a reused, stale iteration matrix once let a spurious oscillation grow in C1.
    def run(tick):
        plant = ErlsPlant(SPEC, (12, 16, 16), max_step_s=2.5e-4)
        plant.reset(0.0)
        hold, per = plant.holding_torque_nm, round(TICK / tick)
        out = []
        for k in range(round(0.6 / tick)):
            m = plant.advance(hold + (0.3 if k * tick >= 0.1 - 1e-12 else 0.0), tick)
            if (k + 1) % per == 0:
                out.append(m.c1_per_m)
        return np.array(out)
    coarse, fine = run(TICK), run(2.5e-4)
    assert np.max(np.abs(coarse - fine)) < 1e-5 * np.ptp(fine)


def test_a_torque_step_is_not_failed_by_the_rate_left_at_rest():
    # At rest Newton's corrections are round-off (1e-20 to 1e-17 m), and the contraction rate
    # measured between two of them, which the next step starts from, is any number.  The
    # stepper once judged divergence at a step's first iteration on that rate: a 0.3 N m torque
    # step at a 62.5 us step failed on a rate of 1.46 left from rest, although its own
    # iterations contract at 2e-8.  Left at 1.5 on purpose here, the step must converge to the
    # response of the same plant with the rate it measured, to the Newton tolerance: the two
    # differ by iterates within 1e-10 m of each other, far below 1e-6 of the response.
    def run(rate_at_step):
        plant = ErlsPlant(SPEC, max_step_s=6.25e-5)
        plant.reset(0.0)
        hold = plant.holding_torque_nm
        for _ in range(round(0.1 / TICK)):
            plant.advance(hold, TICK)
        if rate_at_step is not None:
            plant.kernel_arrays()[5][A_RATE] = rate_at_step
        out = [plant.advance(hold + 0.3, TICK) for _ in range(round(0.05 / TICK))]
        assert plant.status == "running", plant.message
        return np.array([(m.alpha_rad, m.c1_per_m) for m in out])
    measured, left = run(None), run(1.5)
    assert np.all(np.abs(left - measured) <= 1e-6 * np.ptp(measured, axis=0))


@pytest.mark.parametrize("step_s", [3.125e-5, 6.25e-5])
def test_a_torque_step_at_small_steps_completes(step_s):
    # The same failure as above from the rate the rest actually left: before the fix main's
    # stepper failed the first step of this 0.3 N m torque step at 31.25 us, and eq. (23) with
    # another summation order (the same to round-off) at 62.5 us.  A smaller step only makes
    # the Newton iteration contract faster: it must complete at any step.
    plant = ErlsPlant(SPEC, max_step_s=step_s)
    plant.reset(0.0)
    hold = plant.holding_torque_nm
    for k in range(round(0.12 / TICK)):
        plant.advance(hold + (0.3 if k * TICK >= 0.1 - 1e-12 else 0.0), TICK)
    assert plant.status == "running", plant.message


def test_linearised_modes_carry_rayleighs_damping_ratios():
    """Rayleigh damping C = beta M + gamma K (eq. 21) gives each mode of circular frequency w
    the damping ratio beta / (2 w) + gamma w / 2 (0.52 % for the follower's 35.7 Hz, 1.08 %
    for the crank's 75.8 Hz): the eigenvalues of the linearised (Mhat, C, Klin) of eq. (23)
    have it to 1e-3 (measured 4e-5; the q row's coupling makes the damping not exactly
    proportional)."""
    model = build_erls(SPEC, (2, 3, 3))
    M, C, K = linearized(model, static_equilibrium(model, 0.0))
    n = M.shape[0]
    A = np.block([[np.zeros((n, n)), np.eye(n)],
                  [-np.linalg.solve(M, K), -np.linalg.solve(M, C)]])
    lam = np.linalg.eigvals(A)
    lam = lam[lam.imag > 1.0]
    lam = lam[np.argsort(lam.imag)][:5]
    w = np.abs(lam)
    rayleigh = SPEC.rayleigh_mass_1_per_s / (2 * w) + SPEC.rayleigh_stiffness_s * w / 2
    assert w[0] / (2 * math.pi) == pytest.approx(35.7, abs=0.1)
    np.testing.assert_allclose(-lam.real / w, rayleigh, rtol=1e-3)
