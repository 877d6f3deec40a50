"""The elastic basis of the modal ERLS twin: u_in = Phi(q) eta, one basis per pose of a grid.

At each pose q of a uniform grid the basis holds (``docs/architecture.md``, "The modal ERLS
twin", eqs. (M1)-(M3)):

* the lowest ``n_modes`` modes of the elastic block of eq. (23) with the ERLS angle held,
  K_uu phi = w^2 M_uu phi (crank, coupler, follower bending: 34, 51, 73 Hz on the prototype);
* the static shapes K_uu^-1 f of the four loads eq. (23) puts on the elastic rows: gravity
  f_g, the rigid acceleration M S (times q''), the centripetal load M dS/dq (times q'^2) and
  the motor torque e_A.  With them the static deflection under any torque is in the basis
  exactly, and the gauges' quasi-static curvature with it (three modes alone leave C1 17 % off
  at rest);

re-orthonormalised in the mass M_uu (modes first, then the static shapes by Gram-Schmidt), and
carried from pose to pose without a jump: each pose's basis is rotated within its span to the
nearest (orthogonal Procrustes in the M_uu inner product) of the previous pose's.  Its
derivatives Phi_q, Phi_qq (the transport terms) are those of a cubic spline through the grid.
"""

from __future__ import annotations

import math

import numpy as np
import scipy.linalg
from scipy.interpolate import CubicSpline

from model_builder.erls.kernels import assemble
from model_builder.erls.mesh import ErlsModel
from model_builder.errors import ArgumentError, SpecError
from model_builder.kinematics import can_assemble, dx_c_dq
from model_builder.spec import MAX_MODAL_MODES

STATIC_LOADS = ("gravity", "rigid_acceleration", "centripetal", "motor_torque")
"""The loads whose static shapes augment the modes, in this order."""
# A retained mode closer than this ratio to the first one left out would make the basis jump
# where the two cross (the grid then needs another mode count).
MIN_GAP_RATIO = 1.05
# The slow and fast blocks of the basis must be this far apart in frequency at every pose.
SLOW_FAST_GAP = 1.2


def elastic_block(model: ErlsModel, q_rad: float) -> tuple[np.ndarray, np.ndarray, dict]:
    """``(M_uu, K_uu, loads)`` of eq. (23) at ERLS angle ``q_rad``: the mass and stiffness of the
    independent elastic DOFs and the four load vectors of :data:`STATIC_LOADS` on them."""
    a = model.arrays
    idx = model.independent
    M, K, _, fg, S, dS = assemble(a, float(q_rad))
    e_a = np.zeros(S.size)
    e_a[a.dof_a] = 1.0
    loads = {"gravity": fg[idx], "rigid_acceleration": (M @ S)[idx],
             "centripetal": (M @ dS)[idx], "motor_torque": e_a[idx]}
    return M[np.ix_(idx, idx)], K[np.ix_(idx, idx)], loads


def pose_basis(model: ErlsModel, q_rad: float, n_modes: int
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The M_uu-orthonormal basis at one pose (columns: modes, then static shapes), M_uu, and
    the frequencies (Hz) of the first ``n_modes + 1`` held-q modes."""
    M, K, loads = elastic_block(model, q_rad)
    w2, shapes = scipy.linalg.eigh(K, M, subset_by_index=(0, n_modes))
    columns = [shapes[:, :n_modes]] + [np.linalg.solve(K, loads[name])[:, None]
                                       for name in STATIC_LOADS]
    B = np.hstack(columns)
    for j in range(n_modes, B.shape[1]):
        v = B[:, j]
        for _ in range(2):                      # twice: Gram-Schmidt to round-off
            v = v - B[:, :j] @ (B[:, :j].T @ (M @ v))
        B[:, j] = v / math.sqrt(v @ M @ v)
    # Ritz vectors: the basis that diagonalises K within its span, lowest frequency first.
    ritz_w2, V = np.linalg.eigh(B.T @ K @ B)
    return B @ V, M, np.sqrt(np.maximum(w2, 0.0)) / (2.0 * math.pi), \
        np.sqrt(np.maximum(ritz_w2, 0.0)) / (2.0 * math.pi)


def aligned(basis: np.ndarray, previous: np.ndarray, mass: np.ndarray) -> np.ndarray:
    """``basis`` rotated within its span to the nearest of ``previous`` (both M-orthonormal):
    basis R with R the orthogonal polar factor of basis^T M previous."""
    if basis.shape[1] == 0:
        return basis
    u, _, vt = np.linalg.svd(basis.T @ mass @ previous)
    return basis @ (u @ vt)


def pose_grid(model: ErlsModel, margin_rad: float, step_rad: float) -> np.ndarray:
    """Uniform ERLS angles (rad) covering the spec's operating range widened by ``margin_rad``
    on both sides, stopped short of where the linkage cannot assemble or its ERLS definition
    becomes singular (dx_C/dq changing sign)."""
    spec = model.spec
    lo, hi = spec.alpha_range_rad
    geom = spec.geometry
    n_lo = math.ceil((margin_rad + 1e-12) / step_rad)
    n_hi = math.ceil((hi - lo + margin_rad) / step_rad)
    sign = math.copysign(1.0, dx_c_dq(geom, lo))

    def regular(q: float) -> bool:
        return can_assemble(geom, q) and dx_c_dq(geom, q) * sign > 1e-3 * geom.crank_m

    nodes = [lo]
    for direction, count in ((-1, n_lo), (1, n_hi)):
        for k in range(1, count + 1):
            q = lo + direction * k * step_rad
            if not regular(q):
                break
            nodes.append(q)
    grid = np.array(sorted(nodes))
    if grid[-1] < hi or grid[0] > lo:
        raise SpecError("operating_range", f"the ERLS is singular within the operating range "
                        f"[{math.degrees(lo):.2f}, {math.degrees(hi):.2f}] deg", spec.source)
    return grid


def pose_bases(model: ErlsModel, grid: np.ndarray, n_modes: int, slow_limit_hz: float
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray, int, float]:
    """Basis at every pose of ``grid``, its first and second derivatives in q, how many of its
    columns are slow, and the highest slow frequency.

    The columns are the Ritz vectors of the span (modes and static shapes), split into a slow
    block, which the step integrates, and a fast block above it, whose coordinates follow their
    loads statically (eq. (M9)).  The fast block holds every Ritz vector above
    ``slow_limit_hz`` at some pose, unless the two blocks come within
    :data:`SLOW_FAST_GAP` of each other at some pose (the split would not be smooth there):
    then the slowest of them joins the slow block, and the step must resolve it.  Each block
    is carried from pose to pose on its own.

    Returns ``(Phi, Phi_q, Phi_qq, n_slow, slow_top_hz)``, the arrays of shape
    (poses, n_in, n_modes + 4).

    Raises
    ------
    ArgumentError
        If ``n_modes`` is outside [1, MAX_MODAL_MODES] or the model has too few DOFs for it.
    SpecError
        If a kept mode comes within 5 % of the first one left out somewhere on the grid.
    """
    n_in = model.n_dof - 1
    if not (1 <= n_modes <= MAX_MODAL_MODES and n_modes + len(STATIC_LOADS) < n_in):
        raise ArgumentError("n_modes", f"expected a mode count in [1, "
                            f"{min(MAX_MODAL_MODES, n_in - len(STATIC_LOADS) - 1)}] for mesh "
                            f"{model.mesh}, got {n_modes!r}")
    poses = []
    for q in grid:
        basis, mass, freqs, ritz = pose_basis(model, float(q), n_modes)
        if freqs[n_modes] < MIN_GAP_RATIO * freqs[n_modes - 1]:
            raise SpecError("mesh", f"mode {n_modes} ({freqs[n_modes - 1]:.2f} Hz) and mode "
                            f"{n_modes + 1} ({freqs[n_modes]:.2f} Hz) nearly coincide at q = "
                            f"{math.degrees(q):.2f} deg: keep {n_modes + 1} modes",
                            model.spec.source)
        poses.append((basis, mass, ritz))
    ritz = np.array([r for _, _, r in poses])
    n_slow = slow_count(ritz, n_modes, slow_limit_hz)
    bases, previous = [], None
    for basis, mass, _ in poses:
        if previous is not None:
            basis = np.hstack([aligned(basis[:, :n_slow], previous[:, :n_slow], mass),
                               aligned(basis[:, n_slow:], previous[:, n_slow:], mass)])
        bases.append(basis)
        previous = basis
    phi = np.array(bases)
    spline = CubicSpline(grid, phi, axis=0)
    return phi, spline(grid, 1), spline(grid, 2), n_slow, float(ritz[:, n_slow - 1].max())


def slow_count(ritz_hz: np.ndarray, n_modes: int, slow_limit_hz: float) -> int:
    """How many Ritz vectors are slow, from their frequencies at every pose (poses x m): all
    but those above ``slow_limit_hz`` somewhere, fewer fast ones where the blocks would not
    be :data:`SLOW_FAST_GAP` apart at every pose; the modes are always slow."""
    m = ritz_hz.shape[1]
    n_fast = min(int(np.sum(ritz_hz > slow_limit_hz, axis=1).max()), m - n_modes)
    while n_fast > 0 and np.any(ritz_hz[:, m - n_fast]
                                < SLOW_FAST_GAP * ritz_hz[:, m - n_fast - 1]):
        n_fast -= 1
    return m - n_fast
