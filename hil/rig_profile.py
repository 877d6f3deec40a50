"""The rig profile: what the emulated prototype does differently from the model, and how it is run.

A profile (``hil/profiles/*.toml``, read with :mod:`model_builder.tables`) holds the rig's known
differences from the linkage spec -- per-link EJ scale factors, lumped-mass changes at B and C,
the drive's torque gain and friction, the strain gauges' noise and bias -- and the Exudyn mesh,
step and tick the emulator runs with.

- :func:`rig_spec`: spec + profile -> the spec the emulator's plant is built from;
- :func:`rig_modes`, :func:`rig_frequencies`: that plant's linearised modes, and the
  frequencies its time integration plays (:func:`integrator_frequency_ratio`: the
  generalized-alpha step lengthens every period a little);
- :func:`fit_stiffness_scales`: the EJ factors that make it play measured frequencies
  (Table 2 of [Trevisani 2003]);
- :func:`motor_friction` and :func:`check_friction_sampling`: the drive's friction as the one
  law of :mod:`model_builder.friction` (which the twin's plant runs too), and the bound that
  keeps its once-per-tick evaluation sound.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from model_builder.engines import compute_modes
from model_builder.errors import ArgumentError, SpecError
from model_builder.friction import FRICTION_SAMPLING_LIMIT, MotorFriction
from model_builder.link_mesh import check_mesh
from model_builder.modal import ModalResult
from model_builder.spec import LinkageSpec
from model_builder.tables import TableReader, read_toml

PROFILES_DIR = Path(__file__).parent / "profiles"
DEFAULT_PROFILE_PATH = PROFILES_DIR / "default.toml"

_TABLES = ("name", "description", "linkage", "plant", "stiffness", "masses", "drive", "gauges")
_PLANT = ("mesh", "max_step_s", "rho_inf", "newton_tolerance", "tick_s")
_STIFFNESS = ("crank_ej_scale", "coupler_ej_scale", "follower_ej_scale")
_MASSES = ("mass_b_delta_kg", "mass_c_delta_kg")
_DRIVE = ("torque_gain", "coulomb_friction_nm", "viscous_friction_nm_s_per_rad",
          "friction_smoothing_rad_per_s", "watchdog_timeout_s")
_GAUGES = ("noise_c1_per_m", "noise_c3_per_m", "bias_c1_per_m", "bias_c3_per_m", "seed")
# Friction evaluated once per tick and held is a sampled damper of slope Tc/w_s + b at rest; on


@dataclass(frozen=True)
class RigProfile:
    """The emulated rig's differences from its linkage spec, and its integration settings.

    Attributes
    ----------
    name : str
    linkage : str
        ``name`` of the linkage spec the profile was made for (checked by :func:`rig_spec`).
    mesh : tuple of int
        ANCF elements on crank, coupler, follower of the emulator's Exudyn plant.
    max_step_s : float
        Its integration step (s).
    rho_inf : float
        Spectral radius at infinite frequency of its generalized-alpha integrator.
    newton_tolerance : float
        Relative tolerance of its Newton iteration.
    tick_s : float
        The rig's sampling time T (s): one tick, one frame.
    ej_scales : tuple of float
        Factors on the spec's flexural stiffness EJ of crank, coupler, follower.
    mass_b_delta_kg, mass_c_delta_kg : float
        Added to the spec's lumped masses at B and C (kg).
    torque_gain : float
        Delivered / commanded motor torque of the drive.
    coulomb_friction_nm : float
        Coulomb friction torque on the motor shaft (N m).
    viscous_friction_nm_s_per_rad : float
        Viscous friction coefficient on the motor shaft (N m s/rad).
    friction_smoothing_rad_per_s : float
        Speed scale of the smoothed Coulomb term, Tc tanh(w / w_s) (rad/s).
    watchdog_timeout_s : float
        The drive's communication watchdog: no valid command for this long trips it (s).
    gauge_noise_per_m : tuple of float
        RMS of the white Gaussian noise on the curvatures C1 and C3 (1/m).
    gauge_bias_per_m : tuple of float
        Constant offsets of the curvatures C1 and C3 (1/m).
    seed : int
        Seed of the gauge noise.
    source : str
        The file the profile came from.
    """

    name: str
    linkage: str
    mesh: tuple[int, int, int]
    max_step_s: float
    rho_inf: float
    newton_tolerance: float
    tick_s: float
    ej_scales: tuple[float, float, float]
    mass_b_delta_kg: float
    mass_c_delta_kg: float
    torque_gain: float
    coulomb_friction_nm: float
    viscous_friction_nm_s_per_rad: float
    friction_smoothing_rad_per_s: float
    watchdog_timeout_s: float
    gauge_noise_per_m: tuple[float, float]
    gauge_bias_per_m: tuple[float, float]
    seed: int
    source: str = "<memory>"


def load_rig_profile(path: str | Path | None = None) -> RigProfile:
    """Read and check a rig profile (default: ``hil/profiles/default.toml``).

    Raises
    ------
    SpecError
        Naming the dotted field, e.g. ``drive.torque_gain``, when a value is missing, unknown,
        of the wrong type or out of range.
    """
    data, source = read_toml(path if path is not None else DEFAULT_PROFILE_PATH)
    return rig_profile_from_reader(TableReader(data, "", source))


def rig_profile_from_reader(top: TableReader) -> RigProfile:
    """Build a checked :class:`RigProfile` from the reader of a whole profile file."""
    top.only(_TABLES)
    plant = top.sub("plant", _PLANT)
    stiffness = top.sub("stiffness", _STIFFNESS)
    masses = top.sub("masses", _MASSES)
    drive = top.sub("drive", _DRIVE)
    gauges = top.sub("gauges", _GAUGES)
    if top.has("description"):
        top.value("description", str)
    mesh = plant.mesh("mesh")
    try:
        check_mesh(mesh, plant.name("mesh"))
    except ArgumentError as exc:
        raise plant.error("mesh", exc.problem) from None
    tick_s = plant.number("tick_s", positive=True, maximum=1.0)
    max_step_s = plant.number("max_step_s", positive=True)
    if max_step_s > tick_s:
        raise plant.error("max_step_s", f"expected at most one tick ({tick_s:g} s), "
                          f"got {max_step_s!r}")
    return RigProfile(
        name=top.value("name", str),
        linkage=top.value("linkage", str),
        mesh=mesh,
        max_step_s=max_step_s,
        rho_inf=plant.number("rho_inf", minimum=0.0, maximum=1.0),
        newton_tolerance=plant.number("newton_tolerance", positive=True, maximum=1e-2),
        tick_s=tick_s,
        ej_scales=tuple(stiffness.number(k, minimum=0.1, maximum=10.0) for k in _STIFFNESS),
        mass_b_delta_kg=masses.number("mass_b_delta_kg"),
        mass_c_delta_kg=masses.number("mass_c_delta_kg"),
        torque_gain=drive.number("torque_gain", minimum=0.1, maximum=10.0),
        coulomb_friction_nm=drive.number("coulomb_friction_nm", minimum=0.0),
        viscous_friction_nm_s_per_rad=drive.number("viscous_friction_nm_s_per_rad",
                                                   minimum=0.0),
        friction_smoothing_rad_per_s=drive.number("friction_smoothing_rad_per_s",
                                                  positive=True),
        watchdog_timeout_s=drive.number("watchdog_timeout_s", positive=True),
        gauge_noise_per_m=(gauges.number("noise_c1_per_m", minimum=0.0),
                           gauges.number("noise_c3_per_m", minimum=0.0)),
        gauge_bias_per_m=(gauges.number("bias_c1_per_m"), gauges.number("bias_c3_per_m")),
        seed=gauges.integer("seed", minimum=0),
        source=top.source,
    )


def rig_spec(spec: LinkageSpec, profile: RigProfile) -> LinkageSpec:
    """The spec of the emulated rig: ``spec`` with the profile's EJ factors and mass changes.

    Raises
    ------
    SpecError
        If the profile was made for another linkage, or a lumped mass would become negative.
    """
    if spec.name != profile.linkage:
        raise SpecError("linkage", f"expected the spec the profile was made for "
                        f"({profile.linkage!r}), got a spec named {spec.name!r}",
                        profile.source)
    masses = {}
    for joint, base, delta in (("b", spec.mass_b_kg, profile.mass_b_delta_kg),
                               ("c", spec.mass_c_kg, profile.mass_c_delta_kg)):
        if base + delta < 0.0:
            raise SpecError(f"masses.mass_{joint}_delta_kg",
                            f"expected >= {-base:g} (the spec's mass is {base:g} kg), "
                            f"got {delta!r}", profile.source)
        masses[f"mass_{joint}_kg"] = base + delta
    return replace(with_ej_scaled(spec, profile.ej_scales), **masses)


def with_ej_scaled(spec: LinkageSpec, scales: tuple[float, float, float]) -> LinkageSpec:
    """A copy of ``spec`` with the EJ of crank, coupler, follower multiplied by ``scales``."""
    return replace(spec, **{link.name: replace(link, flexural_stiffness_nm2=(
        link.flexural_stiffness_nm2 * s)) for link, s in zip(spec.links, scales)})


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


def motor_friction(profile: RigProfile) -> MotorFriction:
    """The drive's shaft friction of ``profile`` in the one friction law
    (:func:`model_builder.friction.friction_torque_nm`: ``-(Tc tanh(w / w_s) + b w)``)."""
    return MotorFriction(profile.coulomb_friction_nm, profile.viscous_friction_nm_s_per_rad,
                         profile.friction_smoothing_rad_per_s)


def check_friction_sampling(spec: LinkageSpec, profile: RigProfile) -> None:
    """Refuse friction too steep at rest for its once-per-tick evaluation on ``spec``'s hub A.

    Raises
    ------
    SpecError
        Naming ``drive.friction_smoothing_rad_per_s`` and the least speed scale that would do.
    """
    slope = motor_friction(profile).slope_at_rest_nm_s_per_rad
    budget = FRICTION_SAMPLING_LIMIT * spec.inertia_a_kgm2 / profile.tick_s
    if slope <= budget:
        return
    room = budget - profile.viscous_friction_nm_s_per_rad
    least = (f"at least {profile.coulomb_friction_nm / room:.3g} rad/s" if room > 0.0 else
             "any (the viscous friction alone is too steep)")
    raise SpecError("drive.friction_smoothing_rad_per_s",
                    f"expected a speed scale of {least} for Coulomb friction "
                    f"{profile.coulomb_friction_nm:g} N m sampled every {profile.tick_s:g} s "
                    f"on J_A = {spec.inertia_a_kgm2:g} kg m^2, got "
                    f"{profile.friction_smoothing_rad_per_s!r}", profile.source)
