"""The emulated rig's modes: its plant's linearised modes, the frequencies its time integration
plays, and the EJ factors that make it play measured ones.

- :func:`rig_modes`, :func:`rig_frequencies`: the rig's linearised modes, and the frequencies
  its time integration plays (:func:`integrator_frequency_ratio`: the generalized-alpha step
  lengthens every period a little);
- :func:`fit_stiffness_scales`: the EJ factors that make it play measured frequencies (Table 2
  of [Trevisani 2003]).
"""

from __future__ import annotations

import math

import numpy as np

from model_builder.engines import compute_modes
from model_builder.errors import ArgumentError
from model_builder.modal import ModalResult
from model_builder.spec import LinkageSpec

from hil.rig_profile import RigProfile, rig_spec, with_ej_scaled


def rig_modes(spec: LinkageSpec, profile: RigProfile, alpha_rad: float = 0.0,
              crank: str = "free") -> ModalResult:
    """Linearised modes of the emulated rig (its spec, its mesh) about the equilibrium at
    ``alpha_rad``."""
    return compute_modes("exudyn", rig_spec(spec, profile), alpha_rad, crank, profile.mesh)


def integrator_frequency_ratio(frequency_hz: float, step_s: float, rho_inf: float) -> float:
    """Frequency an undamped mode has under Exudyn's generalized-alpha, over its true one.

    Exudyn integrates index-3 systems with the generalized-alpha scheme of Arnold and Bruls
    (2007) with Chung and Hulbert's parameters: alpha_m = (2 rho - 1)/(rho + 1),
    alpha_f = rho/(rho + 1), gamma = 1/2 + alpha_f - alpha_m, beta = (gamma + 1/2)^2 / 4.  On
    q'' = -w^2 q its step maps (q, v, a, q'') linearly; the phase of the principal eigenvalue
    pair of that map is the numerical w h.  The ratio is < 1 (the period lengthens) and
    1 - (w h)^2 / 12 to leading order.
    """
    rho = rho_inf
    alpha_m = (2.0 * rho - 1.0) / (rho + 1.0)
    alpha_f = rho / (rho + 1.0)
    gamma = 0.5 + alpha_f - alpha_m
    beta = 0.25 * (gamma + 0.5) ** 2
    h = step_s
    w2 = (2.0 * math.pi * frequency_hz) ** 2
    # A x_{n+1} = B x_n with x = (q, v, a, q''): Newmark updates, the alpha relation between
    # the algorithmic and the true acceleration, and the equation of motion at t_{n+1}.
    a = np.array([[1.0, 0.0, -h * h * beta, 0.0],
                  [0.0, 1.0, -h * gamma, 0.0],
                  [0.0, 0.0, 1.0 - alpha_m, alpha_f - 1.0],
                  [w2, 0.0, 0.0, 1.0]])
    b = np.array([[1.0, h, h * h * (0.5 - beta), 0.0],
                  [0.0, 1.0, h * (1.0 - gamma), 0.0],
                  [0.0, 0.0, -alpha_m, alpha_f],
                  [0.0, 0.0, 0.0, 0.0]])
    lam = np.linalg.eigvals(np.linalg.solve(a, b))
    principal = lam[np.argmax(np.abs(lam.imag))]
    return float(abs(np.angle(principal)) / (h * math.sqrt(w2)))


def played_frequencies(modes: ModalResult, step_s: float, rho_inf: float) -> dict[str, float]:
    """The lowest mode of each link as the time integration plays it (Hz).

    The linearised frequencies (by dominant link) times :func:`integrator_frequency_ratio`:
    what a spectrum of the emulator's response shows.
    """
    return {link: f * integrator_frequency_ratio(f, step_s, rho_inf)
            for link, f in modes.link_frequencies().items()}


def rig_frequencies(spec: LinkageSpec, profile: RigProfile, alpha_rad: float = 0.0
                    ) -> dict[str, float]:
    """The emulated rig's crank-free modes at ``alpha_rad`` as its integration plays them (Hz)."""
    return played_frequencies(rig_modes(spec, profile, alpha_rad), profile.max_step_s,
                              profile.rho_inf)


def fit_stiffness_scales(spec: LinkageSpec, mesh: tuple[int, int, int], step_s: float,
                         rho_inf: float, crank_hz: float, follower_hz: float,
                         alpha_rad: float = 0.0, tolerance: float = 1e-6,
                         max_iterations: int = 10) -> tuple[float, float]:
    """EJ factors of crank and follower that make an Exudyn plant play measured frequencies.

    The crank-free modes at ``alpha_rad`` of the plant at ``mesh``, integrated with
    ``step_s`` and ``rho_inf`` (:func:`played_frequencies`), dominated by crank and follower,
    are driven to ``crank_hz`` and ``follower_hz`` by Newton's method on the log-factors with
    a forward-difference Jacobian.  The coupler keeps its EJ (Table 2 gives no coupler
    frequency).

    Returns
    -------
    (crank_scale, follower_scale) : tuple of float
        Factors on the spec's EJ, both frequencies within ``tolerance`` (relative).

    Raises
    ------
    ArgumentError
        If a target is not positive, or the iteration does not converge.
    """
    if not (crank_hz > 0.0 and follower_hz > 0.0):
        raise ArgumentError("crank_hz, follower_hz", f"expected positive frequencies (Hz), "
                            f"got {crank_hz!r}, {follower_hz!r}")
    target = np.log([crank_hz, follower_hz])

    def log_played(x: np.ndarray) -> np.ndarray:
        scaled = with_ej_scaled(spec, (math.exp(x[0]), 1.0, math.exp(x[1])))
        f = played_frequencies(compute_modes("exudyn", scaled, alpha_rad, "free", mesh),
                               step_s, rho_inf)
        return np.log([f["crank"], f["follower"]])

    x = np.zeros(2)
    step = 1e-3
    for _ in range(max_iterations):
        f = log_played(x)
        if np.max(np.abs(target - f)) < tolerance:
            return (math.exp(x[0]), math.exp(x[1]))
        jacobian = np.column_stack([(log_played(x + step * e) - f) / step for e in np.eye(2)])
        x = x + np.linalg.solve(jacobian, target - f)
    raise ArgumentError("crank_hz, follower_hz", f"the EJ fit did not converge in "
                        f"{max_iterations} iterations (targets {crank_hz} / {follower_hz} Hz)")

