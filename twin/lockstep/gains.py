"""The lockstep twin's Kalman gains: its model linearised about a grid of poses, each solved once.

At poses every few degrees the linearisation of eq. (23) (:func:`model_builder.erls.linearized`,
or the modal twin's, :func:`model_builder.erls_modal.statics.linearized`) is discretised
exactly over T with the torque held (zero-order hold), augmented with the random-walk torque
disturbance ``d`` and the drive's low-pass on the crank angle, and the discrete Riccati equation
gives the steady-state gain and innovation covariance.  The schedule is cached on disk, keyed by
a hash of everything it depends on.
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass, replace
from functools import partial
from pathlib import Path

import numpy as np
import scipy.linalg

from hil.signals import SignalConfig, lowpass_coefficients
from model_builder.erls import build_erls, linearized, modes, static_equilibrium
from model_builder.erls.kernels import assemble
from model_builder.erls.kernels import measure as measure_kernel
from model_builder.erls_modal import ModalModel, build_modal, modal_modes
from model_builder.erls_modal import statics as modal_statics
from model_builder.jit import ROOT_DIR, cache_root, njit, source_hash
from model_builder.spec import LinkageSpec
from twin.loop.configuration import ObserverSettings

CHANNELS = ("alpha", "C1", "C3")
"""The measured channels, in the order of every innovation vector."""
SCHEDULE_PACKAGES = ("model_builder", "hil")
"""The packages a gain schedule is computed from, keyed whole (:func:`schedule_key`)."""
_THIS_MODULE = Path(__file__).resolve().relative_to(ROOT_DIR)


@dataclass(frozen=True, eq=False)
class GainSchedule:
    """Steady-state Kalman gains of the linearised twin at a grid of poses.

    Attributes
    ----------
    alpha_rad : ndarray, shape (p,)
        The poses (measured crank angle).
    gain : ndarray, shape (p, 2n + 2, 3)
        Gain from the innovation (alpha rad, C1, C3 1/m) to the correction of
        ``[x (n), v (n), d (N m), drive-filter alpha (rad)]``.
    innovation_cov : ndarray, shape (p, 3, 3)
        Steady-state innovation covariance S = H P H^T + R.
    frequencies_hz : ndarray, shape (p, 3)
        The twin's lowest crank-, coupler- and follower-dominated modes at each pose (crank
        free), for the frequency tracker.
    """

    alpha_rad: np.ndarray
    gain: np.ndarray
    innovation_cov: np.ndarray
    frequencies_hz: np.ndarray

    def at(self, alpha_rad: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(gain, innovation covariance, link frequencies) interpolated at ``alpha_rad``."""
        j, w = schedule_pose(self.alpha_rad, float(alpha_rad))
        return ((1 - w) * self.gain[j] + w * self.gain[j + 1],
                (1 - w) * self.innovation_cov[j] + w * self.innovation_cov[j + 1],
                (1 - w) * self.frequencies_hz[j] + w * self.frequencies_hz[j + 1])


@njit(inline="always")
def schedule_pose(grid, alpha_rad):
    """``(j, w)``: a schedule on the increasing poses ``grid`` (rad) at ``alpha_rad`` is
    (1 - w) row j + w row j + 1, held beyond the grid's ends (compiled: the lockstep twin's
    kernels read the schedule with it too)."""
    x = min(max(alpha_rad, grid[0]), grid[-1])
    j = min(np.searchsorted(grid, x, side="right") - 1, grid.size - 2)
    return j, (x - grid[j]) / (grid[j + 1] - grid[j])


def schedule_sources() -> list[Path]:
    """Every Python source a gain schedule is computed from: the models and the signal chain
    whole (the linearised model is built by Python of ``model_builder`` that numba's key
    does not see, as ``erls/mesh.py`` and ``erls/statics.py``), and this module."""
    return sorted([p for package in SCHEDULE_PACKAGES for p in (ROOT_DIR / package).rglob("*.py")]
                  + [ROOT_DIR / _THIS_MODULE])


def schedule_key(spec: LinkageSpec, signals: SignalConfig, sampling_time_s: float,
                 settings: ObserverSettings) -> str:
    """A hash of everything the schedule depends on (the cache file's name): the inputs, the
    toolchain and every source of :func:`schedule_sources`."""
    h = hashlib.sha256()
    # The content, not where it was read from: the same linkage from another file is the same.
    for part in (repr(replace(spec, source="")), repr(replace(signals, source="")),
                 repr(sampling_time_s), repr(settings), source_hash()):
        h.update(part.encode())
    for path in schedule_sources():
        h.update(str(path.relative_to(ROOT_DIR)).encode())
        h.update(path.read_bytes())
    return h.hexdigest()[:20]


def gain_schedule(spec: LinkageSpec, signals: SignalConfig, sampling_time_s: float,
                  settings: ObserverSettings, *, cache: bool = True) -> GainSchedule:
    """The gain schedule of the twin (``settings.model``), from the cache when the same inputs
    were seen before."""
    path = cache_root().parent / "observer" / f"{schedule_key(spec, signals, sampling_time_s, settings)}.npz"
    if cache and path.exists():
        data = np.load(path)
        return GainSchedule(data["alpha_rad"], data["gain"], data["innovation_cov"],
                            data["frequencies_hz"])
    lo, hi = spec.alpha_range_rad
    margin = math.radians(settings.grid_margin_deg)
    step = math.radians(settings.grid_step_deg)
    poses = np.arange(lo - margin, hi + margin + 0.5 * step, step)
    if settings.model == "erls-modal":
        twin = build_modal(spec, settings.mesh, spec.erls_modal_modes)
        linear, link_modes = partial(modal_linear, twin), partial(modal_modes, twin)
    else:
        model = build_erls(spec, settings.mesh)
        linear, link_modes = partial(erls_linear, model), partial(modes, model)
    gains, covs, freqs = [], [], []
    for alpha in poses:
        k, s = steady_state_gain(linear(float(alpha)), signals, sampling_time_s, settings)
        gains.append(k)
        covs.append(s)
        links = link_modes(float(alpha)).link_frequencies()
        freqs.append([links["crank"], links["coupler"], links["follower"]])
    schedule = GainSchedule(poses, np.array(gains), np.array(covs), np.array(freqs))
    if cache:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(".tmp.npz")
        np.savez(tmp, alpha_rad=schedule.alpha_rad, gain=schedule.gain,
                 innovation_cov=schedule.innovation_cov, frequencies_hz=schedule.frequencies_hz)
        tmp.replace(path)
    return schedule


@dataclass(frozen=True)
class LinearTwin:
    """A twin linearised about a static equilibrium, torque held: ``mass x'' + damping x' +
    stiffness x = torque tau + forces w`` and ``[alpha, C1, C3] = sensors x``.

    ``forces`` maps white force noise on every elastic DOF and q of the full ERLS into the
    twin's coordinates (the identity for the ERLS; diag(Phi^T, 1) for the modal twin), so both
    twins are told the same model error.
    """

    mass: np.ndarray
    damping: np.ndarray
    stiffness: np.ndarray
    torque: np.ndarray
    sensors: np.ndarray
    forces: np.ndarray


def erls_linear(model, alpha_rad: float) -> LinearTwin:
    """The ERLS linearised at ``alpha_rad`` (eq. (23), :func:`model_builder.erls.linearized`)."""
    st = static_equilibrium(model, alpha_rad)
    Mhat, C, K = linearized(model, st)
    n = Mhat.shape[0]
    x0 = np.append(st.u[model.independent], st.q_rad)
    S = assemble(model.arrays, st.q_rad)[4]
    b = np.zeros(n)                                   # eq. (23): where the motor torque enters
    b[int(np.flatnonzero(model.independent == model.arrays.dof_a)[0])] = 1.0
    b[-1] = S[model.arrays.dof_a]
    return LinearTwin(Mhat, C, K, b, _measurement_jacobian(model, x0), np.eye(n))


def modal_linear(twin: ModalModel, alpha_rad: float) -> LinearTwin:
    """The modal twin linearised at ``alpha_rad`` (its own equations, as its step evaluates
    them, :func:`model_builder.erls_modal.statics.linearized`)."""
    rows, settings = twin.rows, twin.settings()
    st = modal_statics.static_equilibrium(rows, settings, alpha_rad)
    mass, damping, stiffness = modal_statics.linearized(rows, settings, st)
    n = st.x.size
    zero = np.zeros(n)

    def reading(x, torque):
        out = modal_statics.sensors_at(rows, settings, x, zero, torque)[0]
        return np.array([out[0], out[1], out[3]])

    h = 1e-7
    H = np.zeros((3, n))
    for j in range(n):
        e = np.zeros(n)
        e[j] = h
        H[:, j] = (reading(st.x + e, st.torque_nm) - reading(st.x - e, st.torque_nm)) / (2 * h)
    # where the torque enters: the derivative of the right-hand side of eq. (M8) in tau
    b = (modal_statics.mass_and_forces(rows, settings, st.x, zero, st.torque_nm + h)[1]
         - modal_statics.mass_and_forces(rows, settings, st.x, zero, st.torque_nm - h)[1]) / (2 * h)
    forces = np.zeros((n, twin.erls.n_dof))
    forces[:-1, :-1] = twin.basis_at(st.q_rad)[:, :twin.n_slow].T
    forces[-1, -1] = 1.0
    return LinearTwin(mass, damping, stiffness, b, H, forces)


def steady_state_gain(lin: LinearTwin, signals: SignalConfig, T: float,
                      settings: ObserverSettings) -> tuple[np.ndarray, np.ndarray]:
    """Kalman gain and innovation covariance of the linearised twin ``lin``."""
    Mhat, C, K, b, H = lin.mass, lin.damping, lin.stiffness, lin.torque, lin.sensors
    n = Mhat.shape[0]
    Minv = np.linalg.inv(Mhat)
    Ac = np.block([[np.zeros((n, n)), np.eye(n)], [-Minv @ K, -Minv @ C]])
    Bc = np.concatenate([np.zeros(n), Minv @ b])
    big = np.zeros((2 * n + 1, 2 * n + 1))
    big[:2 * n, :2 * n] = Ac * T
    big[:2 * n, 2 * n] = Bc * T
    E = scipy.linalg.expm(big)                        # exact zero-order hold over T
    A, B = E[:2 * n, :2 * n], E[:2 * n, 2 * n]
    lp = lowpass_coefficients(signals.lowpass_rad_per_s, T, signals.lowpass_discretisation)
    N = 2 * n + 2
    Aa = np.zeros((N, N))
    Aa[:2 * n, :2 * n] = A
    Aa[:2 * n, 2 * n] = B                             # the disturbance adds to the torque
    Aa[2 * n, 2 * n] = 1.0                            # random walk
    c_alpha = H[0]
    Aa[2 * n + 1, 2 * n + 1] = lp.a                   # the drive filter on alpha
    Aa[2 * n + 1, :n] += lp.b1 * c_alpha
    Aa[2 * n + 1, :2 * n] += lp.b0 * c_alpha @ A[:n, :]
    Aa[2 * n + 1, 2 * n] += lp.b0 * c_alpha @ B[:n]
    Ha = np.zeros((3, N))
    Ha[0, 2 * n + 1] = 1.0
    Ha[1:, :n] = H[1:]
    sector = 2.0 * math.pi / signals.encoder_sectors_per_rev
    lsb = np.array([signals.curvature_lsb_per_m(1), signals.curvature_lsb_per_m(3)])
    R = np.diag([sector**2 / 12.0, *(np.array(settings.gauge_noise_per_m) ** 2 + lsb**2 / 12.0)])
    Q = np.zeros((N, N))
    Q[2 * n, 2 * n] = settings.torque_walk_nm_per_sqrt_s**2 * T
    Q[:2 * n, :2 * n] += np.outer(B, B) * settings.torque_noise_nm**2
    Bf = np.zeros((2 * n, lin.forces.shape[1]))
    Bf[n:, :] = Minv @ lin.forces * T
    Q[:2 * n, :2 * n] += Bf @ Bf.T * settings.force_noise_n**2
    P = scipy.linalg.solve_discrete_are(Aa.T, Ha.T, Q, R)
    Sv = Ha @ P @ Ha.T + R
    return P @ Ha.T @ np.linalg.inv(Sv), Sv


def _measurement_jacobian(model, x0: np.ndarray, h: float = 1e-7) -> np.ndarray:
    """d[alpha, C1, C3]/dx at ``x0`` by central differences of the sensor kernel."""
    def sensors(x):
        alpha, c, _ = measure_kernel(model.arrays, model.gauge_elements, model.gauge_rows,
                                     model.points, x)
        return np.array([alpha, c[0], c[2]])
    H = np.zeros((3, x0.size))
    for j in range(x0.size):
        e = np.zeros(x0.size)
        e[j] = h
        H[:, j] = (sensors(x0 + e) - sensors(x0 - e)) / (2.0 * h)
    return H
