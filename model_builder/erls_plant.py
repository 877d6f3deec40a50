"""Time integration of the ERLS model and the :class:`ErlsPlant` that the control loop drives.

Eq. (23) is integrated by the generalized-alpha method in the form of Arnold & Bruls (2007) for
M(x) x'' = F(x, x', t): the equations of motion hold exactly at every step end, the algorithmic
accelerations ``a`` carry the alpha_m / alpha_f weighting, second-order accuracy, and a spectral
radius ``rho_inf`` at infinite frequency damps the stiff axial modes the physics does not resolve.
Each step is solved by a modified Newton iteration on the true accelerations with the assembled
iteration matrix  J = Mhat + gamma' C_t + beta' K_t  (mass of eq. (23), velocity Jacobian of the
damping, Coriolis and centripetal terms, elastic stiffness K_in), factorised once per step.  The
dependence of the matrices on q is left out of J: it changes the rate of convergence by a factor
of order h^2 * (gravity stiffness) / (crank inertia) ~ 1e-4, not the converged solution.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from model_builder.erls import (ErlsModel, _measure, _system, build_erls, energies, measure,
                                pack_state, static_equilibrium)
from model_builder.errors import PlantStateError, SolverError
from model_builder.kinematics import AssemblyError, dx_c_dq
from model_builder.plant import Measurement
from model_builder.spec import LinkageSpec

DEFAULT_STEP_S = 2.5e-4
DEFAULT_RHO_INF = 0.9
# Contraction rate assumed before one is measured: forces a second iteration on the first step.
_INITIAL_RATE = 0.5


def gen_alpha_coefficients(rho_inf: float) -> tuple[float, float, float, float]:
    """(alpha_m, alpha_f, gamma, beta) of the generalized-alpha method for spectral radius rho."""
    if not 0.0 <= rho_inf <= 1.0:
        raise ValueError(f"rho_inf must be in [0, 1], got {rho_inf}")
    alpha_m = (2.0 * rho_inf - 1.0) / (rho_inf + 1.0)
    alpha_f = rho_inf / (rho_inf + 1.0)
    gamma = 0.5 + alpha_f - alpha_m
    return alpha_m, alpha_f, gamma, 0.25 * (gamma + 0.5) ** 2


@njit(cache=True)
def _iteration_matrix(a, Mhat, M, K, MG1, S, MdS, MGud, qd, gp, bp):
    """J = Mhat + gp * dR/dx' + bp * dR/dx (q-dependence of the matrices left out).

    dR/dx' holds the damping and Coriolis matrix on the elastic velocities and, in the qdot
    column, the derivative of the centripetal and Coriolis forces, 2 qdot M dS/dq + 2 M_G1 udot.
    """
    n = Mhat.shape[0]
    z = a.dof_zero
    J = Mhat.copy()
    scq = 0.0
    for i in range(n):
        scq += S[i] * 2.0 * (qd * MdS[i] + MGud[i])
    for j in range(n - 1):
        jj = j if j < z else j + 1
        sc = 0.0
        for i in range(n):
            sc += S[i] * (2.0 * qd * MG1[i, jj] + a.beta * M[i, jj])
        J[n - 1, j] += gp * sc
    for i in range(n - 1):
        ii = i if i < z else i + 1
        for j in range(n - 1):
            jj = j if j < z else j + 1
            cu = 2.0 * qd * MG1[ii, jj] + a.beta * M[ii, jj] + a.gamma * K[ii, jj]
            J[i, j] += gp * cu + bp * K[ii, jj]
        J[i, n - 1] += gp * 2.0 * (qd * MdS[ii] + MGud[ii])
    J[n - 1, n - 1] += gp * scq
    return J


@njit(cache=True)
def _lu_factor(A):
    """Dense LU factorisation with partial pivoting, in place; returns the pivot rows."""
    n = A.shape[0]
    piv = np.empty(n, dtype=np.int64)
    for k in range(n):
        p = k
        for i in range(k + 1, n):
            if abs(A[i, k]) > abs(A[p, k]):
                p = i
        piv[k] = p
        if p != k:
            for j in range(n):
                A[k, j], A[p, j] = A[p, j], A[k, j]
        inv_pivot = 1.0 / A[k, k]
        for i in range(k + 1, n):
            A[i, k] *= inv_pivot
            f = A[i, k]
            for j in range(k + 1, n):
                A[i, j] -= f * A[k, j]
    return piv


@njit(cache=True)
def _lu_solve(LU, piv, b):
    """Solve A x = b from :func:`_lu_factor`'s output."""
    n = b.size
    x = b.copy()
    for k in range(n):
        p = piv[k]
        if p != k:
            x[k], x[p] = x[p], x[k]
    for i in range(n):
        for j in range(i):
            x[i] -= LU[i, j] * x[j]
    for i in range(n - 1, -1, -1):
        for j in range(i + 1, n):
            x[i] -= LU[i, j] * x[j]
        x[i] /= LU[i, i]
    return x


@njit(cache=True)
def _band_factor(A, m, bw):
    """LU without pivoting of the leading m x m block of A, band |i - j| <= bw, in place.

    Returns False if a pivot falls below 1e-12 of the block's largest diagonal entry (the caller
    then falls back to :func:`_lu_factor`).
    """
    scale = 0.0
    for k in range(m):
        scale = max(scale, abs(A[k, k]))
    for k in range(m):
        if abs(A[k, k]) <= 1e-12 * scale:
            return False
        inv_pivot = 1.0 / A[k, k]
        last = min(k + bw + 1, m)
        for i in range(k + 1, last):
            A[i, k] *= inv_pivot
            f = A[i, k]
            if f != 0.0:
                for j in range(k + 1, last):
                    A[i, j] -= f * A[k, j]
    return True


@njit(cache=True)
def _band_solve(LU, m, bw, b):
    """Solve with the leading block factorised by :func:`_band_factor`."""
    x = b.copy()
    for i in range(m):
        for j in range(max(0, i - bw), i):
            x[i] -= LU[i, j] * x[j]
    for i in range(m - 1, -1, -1):
        for j in range(i + 1, min(i + bw + 1, m)):
            x[i] -= LU[i, j] * x[j]
        x[i] /= LU[i, i]
    return x


@njit(cache=True)
def _factor(J, bw):
    """Factorise the iteration matrix J = [[A, b], [c^T, d]] (A banded, the q border dense).

    Returns ``(LU, piv, z, schur, banded)``: with ``banded``, LU holds the band factors of A,
    z = A^-1 b and schur = d - c.z; otherwise LU, piv are a dense pivoted factorisation of J.
    """
    n = J.shape[0]
    m = n - 1
    LU = J.copy()
    if _band_factor(LU, m, bw):
        z = _band_solve(LU, m, bw, J[:m, m].copy())
        schur = J[m, m] - J[m, :m] @ z
        if abs(schur) > 1e-12 * abs(J[m, m]):
            return LU, np.empty(0, dtype=np.int64), z, schur, True
    LU = J.copy()
    return LU, _lu_factor(LU), np.empty(0), 0.0, False


@njit(cache=True)
def _solve(J, LU, piv, z, schur, banded, bw, r):
    """Solve J x = r with the output of :func:`_factor` (J is the unfactorised matrix)."""
    if not banded:
        return _lu_solve(LU, piv, r)
    m = r.size - 1
    y = _band_solve(LU, m, bw, r[:m].copy())
    xq = (r[m] - J[m, :m] @ y) / schur
    x = np.empty(m + 1)
    x[:m] = y - z * xq
    x[m] = xq
    return x


@njit(cache=True)
def _advance(a, x, v, acc, xdd, torque, h, n_sub, coef, tol, max_iter, rate):
    """``n_sub`` generalized-alpha steps of size h under a constant torque.

    The last step iterates at least twice so that the contraction rate the stop test relies on
    is measured afresh every call.  Returns ``(x, v, acc, xdd, n_done, n_iter, rate, ok)``; on
    failure the state is the last converged one and ``n_done`` the steps completed.
    """
    n_iter = 0
    for k in range(n_sub):
        x1, v1, acc1, xdd1, it, rate1, ok = _gen_alpha_step(
            a, x, v, acc, xdd, torque, h, coef, tol, max_iter, rate, 2 if k == n_sub - 1 else 1)
        n_iter += it
        if not ok:
            return x, v, acc, xdd, k, n_iter, rate, False
        x, v, acc, xdd, rate = x1, v1, acc1, xdd1, rate1
    return x, v, acc, xdd, n_sub, n_iter, rate, True


@njit(cache=True)
def _tick(a, gauge_elements, gauge_rows, points, x, v, acc, xdd, torque, h, n_sub, coef, tol,
          max_iter, rate):
    """:func:`_advance`, then the sensors at the end: one compiled call per control tick."""
    x, v, acc, xdd, n_done, n_iter, rate, ok = _advance(a, x, v, acc, xdd, torque, h, n_sub,
                                                        coef, tol, max_iter, rate)
    alpha, c, xy = _measure(a, gauge_elements, gauge_rows, points, x)
    return x, v, acc, xdd, n_done, n_iter, rate, ok, alpha, c, xy


@njit(cache=True)
def _gen_alpha_step(a, x, v, acc, xdd, torque, h, coef, tol, max_iter, rate, min_iter):
    """One generalized-alpha step of eq. (23).

    ``coef = (alpha_m, alpha_f, gamma, beta)``.  The iteration matrix is assembled and factorised
    at the predicted state.  The iteration stops when the displacement error left, estimated as
    rate / (1 - rate) times the last correction with the contraction rate of the previous
    iteration (or step), is below ``tol``, after at least ``min_iter`` iterations.  Returns
    ``(x, v, acc, xdd, n_iter, rate, ok)``.
    """
    alpha_m, alpha_f, gam, bet = coef
    bp = h * h * bet * (1.0 - alpha_f) / (1.0 - alpha_m)
    gp = h * gam * (1.0 - alpha_f) / (1.0 - alpha_m)
    bw = a.half_bandwidth
    xdd_new = xdd.copy()
    x_pred = x + h * v + h * h * (0.5 - bet) * acc
    v_pred = v + h * (1.0 - gam) * acc
    norm_old = -1.0
    for it in range(max_iter):
        acc_new = ((1.0 - alpha_f) * xdd_new + alpha_f * xdd - alpha_m * acc) / (1.0 - alpha_m)
        x_new = x_pred + h * h * bet * acc_new
        v_new = v_pred + h * gam * acc_new
        Mhat, F, M, K, MG1, S, MdS, MGud = _system(a, x_new, v_new, torque)
        if it == 0:
            J = _iteration_matrix(a, Mhat, M, K, MG1, S, MdS, MGud, v_new[-1], gp, bp)
            LU, piv, z, schur, banded = _factor(J, bw)
        r = F.copy()
        for i in range(r.size):
            for j in range(r.size):
                r[i] -= Mhat[i, j] * xdd_new[j]
        delta = _solve(J, LU, piv, z, schur, banded, bw, r)
        xdd_new += delta
        norm = bp * np.max(np.abs(delta))
        if norm_old > 0.0:
            rate = norm / norm_old
        # A correction a thousand times below tolerance is round-off: its ratio to the previous
        # one says nothing about convergence.
        converged = norm < 1e-3 * tol or (rate < 1.0 and rate / (1.0 - rate) * norm < tol)
        if converged and it + 1 >= min_iter:
            acc_new = ((1.0 - alpha_f) * xdd_new + alpha_f * xdd - alpha_m * acc) / (1.0 - alpha_m)
            return (x_pred + h * h * bet * acc_new, v_pred + h * gam * acc_new, acc_new,
                    xdd_new, it + 1, rate, True)
        if rate >= 1.0 and not converged:
            break
        norm_old = norm
    return x, v, acc, xdd, it + 1, 0.5, False


class ErlsPlant:
    """The ERLS model of a :class:`LinkageSpec` as a :class:`~model_builder.plant.Plant`.

    Parameters
    ----------
    spec : LinkageSpec
    mesh : tuple of int, optional
        Elements per link; default ``spec.erls_mesh``.
    max_step_s : float
        Largest integration step (s); each ``advance`` uses the fewest equal steps not above it.
    rho_inf : float
        Spectral radius of the generalized-alpha method at infinite frequency.
    tol : float
        Newton tolerance on the displacement correction (m or rad).
    max_iter : int
        Newton iterations per step before the step is declared failed.

    Attributes
    ----------
    status : str
        ``"unset"`` before the first reset, ``"running"``, or ``"failed"`` after a Newton failure
        (``message`` says why); a failed plant must be reset before it steps again.
    n_steps, n_iterations : int
        Integration steps and Newton iterations since the last reset.
    """

    name = "erls"

    def __init__(self, spec: LinkageSpec, mesh: tuple[int, int, int] | None = None, *,
                 max_step_s: float = DEFAULT_STEP_S, rho_inf: float = DEFAULT_RHO_INF,
                 tol: float = 1e-10, max_iter: int = 8) -> None:
        self.model: ErlsModel = build_erls(spec, mesh)
        self.max_step_s = float(max_step_s)
        self.coefficients = gen_alpha_coefficients(rho_inf)
        self.tol = float(tol)
        self.max_iter = int(max_iter)
        self.status = "unset"
        self.message = ""
        self.t_s = 0.0
        self.n_steps = 0
        self.n_iterations = 0
        self._holding = math.nan
        self._rate = _INITIAL_RATE
        n = self.model.n_dof
        self._x, self._v, self._acc, self._xdd = (np.zeros(n) for _ in range(4))

    @property
    def spec(self) -> LinkageSpec:
        return self.model.spec

    @property
    def holding_torque_nm(self) -> float:
        """Motor torque (N m) holding the equilibrium of the last reset."""
        return self._holding

    @property
    def state(self) -> tuple[np.ndarray, np.ndarray]:
        """Copies of ``x = [u_in, q]`` and its rate."""
        return self._x.copy(), self._v.copy()

    def reset(self, alpha0_rad: float) -> Measurement:
        """Static equilibrium at measured crank angle ``alpha0_rad``, at rest, t = 0."""
        st = static_equilibrium(self.model, alpha0_rad)
        self._x = pack_state(self.model, st.q_rad, st.u)
        self._v = np.zeros_like(self._x)
        self._acc = np.zeros_like(self._x)
        self._xdd = np.zeros_like(self._x)
        self._holding = st.torque_nm
        self._rate = _INITIAL_RATE
        self.t_s = 0.0
        self.n_steps = 0
        self.n_iterations = 0
        self.status, self.message = "running", ""
        return self.measure()

    def advance(self, torque_nm: float, dt_s: float) -> Measurement:
        """Hold ``torque_nm`` for ``dt_s`` (zero-order hold) and return the measurement.

        Raises
        ------
        PlantStateError
            If the plant was not reset or has failed.
        SolverError
            If a Newton iteration does not converge (the plant is then ``failed``).
        """
        if self.status != "running":
            raise PlantStateError(f"ERLS plant is {self.status}: {self.message or 'reset first'}")
        if not dt_s > 0.0:
            raise ValueError(f"dt_s must be positive, got {dt_s}")
        n_sub = max(1, math.ceil(dt_s / self.max_step_s - 1e-9))
        h = dt_s / n_sub
        md = self.model
        (self._x, self._v, self._acc, self._xdd, n_done, n_iter, self._rate, ok, alpha, c,
         xy) = _tick(md.arrays, md.gauge_elements, md.gauge_rows, md.points, self._x, self._v,
                     self._acc, self._xdd, float(torque_nm), h, n_sub, self.coefficients,
                     self.tol, self.max_iter, self._rate)
        self.n_iterations += n_iter
        self.n_steps += n_done
        self.t_s += n_done * h
        if not ok:
            self.status = "failed"
            self.message = (f"Newton did not converge in {self.max_iter} iterations at "
                            f"t = {self.t_s:.6f} s (step {h:.2e} s){self._singularity_note()}")
            raise SolverError(self.message)
        return Measurement(self.t_s, float(alpha), float(c[0]), float(c[1]), float(c[2]),
                           tuple(xy[sl] for sl in md.link_slices))

    def _singularity_note(self) -> str:
        """Why a step may fail: the ERLS definition or the linkage near a singular pose."""
        q = float(self._x[-1])
        try:
            rate = dx_c_dq(self.spec.geometry, q)
        except AssemblyError:
            return f"; the linkage cannot assemble at q = {math.degrees(q):.2f} deg"
        if abs(rate) < 0.1 * self.spec.crank.length_m:
            return (f"; at q = {math.degrees(q):.2f} deg dx_C/dq = {rate:.3f} m/rad: the ERLS "
                    f"(horizontal displacement at C zeroed) is close to singular")
        return ""

    def measure(self) -> Measurement:
        """The sensors' view of the current state."""
        alpha, c, points = measure(self.model, self._x)
        return Measurement(self.t_s, alpha, float(c[0]), float(c[1]), float(c[2]), points)

    def energies(self) -> tuple[float, float, float]:
        """Kinetic, gravity, strain energy (J) of the current state (see erls.energies)."""
        return energies(self.model, self._x, self._v)
