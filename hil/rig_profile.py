"""The rig profile: the emulated prototype described completely by its own file.

A profile (``hil/profiles/*.toml``, read with :mod:`model_builder.tables`) names the rig's base
linkage spec (``base_spec``: a built-in name, ``model_builder/linkages/NAME.toml``, or a path
relative to the profile) and holds the rig's known differences from it -- per-link EJ scale
factors, lumped-mass changes at B and C, the drive's torque gain and friction, the strain
gauges' noise and bias -- and the Exudyn mesh, step and tick the emulator runs with.  A profile
without ``base_spec`` (written before it existed) is a difference from the built-in spec.  The
host's spec never enters: a rig does not change when the twin's model does.

- :func:`rig_spec`: base spec + profile -> the spec the emulator's plant is built from, and
  :func:`rig_spec_text`: its TOML text (the base file's text with those numbers changed, each
  with its old value in a comment), whose SHA-256 is the rig's identity in ``twin run``'s
  report;
- :func:`motor_friction`: the drive's friction as the one law of :mod:`model_builder.friction`
  (which the twin's plant runs too).
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path

from model_builder.errors import ArgumentError, SpecError
from model_builder.friction import MotorFriction
from model_builder.link_mesh import check_mesh
from model_builder.spec import DEFAULT_SPEC_PATH, LinkageSpec, load_spec
from model_builder.spec_text import LINKAGES_DIR, edited_spec_text
from model_builder.tables import TableReader, read_toml

PROFILES_DIR = Path(__file__).parent / "profiles"
DEFAULT_PROFILE_PATH = PROFILES_DIR / "default.toml"

_TABLES = ("name", "description", "base_spec", "linkage", "plant", "stiffness", "masses",
           "drive", "gauges")
_PLANT = ("mesh", "max_step_s", "rho_inf", "newton_tolerance", "tick_s")
_STIFFNESS = ("crank_ej_scale", "coupler_ej_scale", "follower_ej_scale")
_MASSES = ("mass_b_delta_kg", "mass_c_delta_kg")
_DRIVE = ("torque_gain", "coulomb_friction_nm", "viscous_friction_nm_s_per_rad",
          "friction_smoothing_rad_per_s", "watchdog_timeout_s")
_GAUGES = ("noise_c1_per_m", "noise_c3_per_m", "bias_c1_per_m", "bias_c3_per_m", "seed")


@dataclass(frozen=True)
class RigProfile:
    """The emulated rig's differences from its linkage spec, and its integration settings.

    Attributes
    ----------
    name : str
    base_spec : Path
        The rig's base linkage spec file (``base_spec``; the built-in spec for a profile that
        names none).
    linkage : str
        ``name`` of that spec (checked by :func:`rig_spec`).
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
    base_spec: Path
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
    base_spec, linkage = _base_spec(top)
    return RigProfile(
        name=top.value("name", str),
        base_spec=base_spec,
        linkage=linkage,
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


def _base_spec(top: TableReader) -> tuple[Path, str]:
    """The base spec's file and name: ``base_spec`` (a built-in name or a path relative to the
    profile), or the built-in spec; ``linkage``, when given, must be that spec's name."""
    if top.has("base_spec"):
        given = top.value("base_spec", str)
        path = (LINKAGES_DIR / f"{given}.toml" if "/" not in given and not given.endswith(
            ".toml") else Path(top.source).parent / given)
        if not path.is_file():
            builtin = ", ".join(sorted(p.stem for p in LINKAGES_DIR.glob("*.toml")))
            raise top.error("base_spec", f"expected a built-in spec name ({builtin}) or the "
                            f"path of a spec file (relative to the profile), got {given!r} "
                            f"(no file {path})")
    else:
        path = DEFAULT_SPEC_PATH
    try:
        name = load_spec(path).name
    except SpecError as exc:
        raise top.error("base_spec", f"expected a valid linkage spec, got {path}: "
                        f"{exc}") from None
    if top.has("linkage"):
        linkage = top.value("linkage", str)
        if linkage != name:
            where = ("the built-in spec; name another with base_spec = ..."
                     if not top.has("base_spec") else str(path))
            raise top.error("linkage", f"expected the base spec's name {name!r} ({where}), "
                            f"got {linkage!r}")
    elif not top.has("base_spec"):
        top.value("linkage", str)                      # required without a base_spec
    return path, name


def rig_spec(spec: LinkageSpec, profile: RigProfile) -> LinkageSpec:
    """The spec of the emulated rig: the base ``spec`` with the profile's EJ factors, mass
    changes and drive friction (its ``[motor]`` numbers: what the drive adds around the plant).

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
    return replace(with_ej_scaled(spec, profile.ej_scales), motor_friction=motor_friction(
        profile), **masses)


def rig_spec_text(profile: RigProfile) -> str:
    """The TOML text of the emulated rig's spec: the base spec file's text with the numbers
    :func:`rig_spec` changes (exactly, each with its old value in a comment); the base text
    itself when the profile changes nothing.

    Raises
    ------
    SpecError
        As :func:`rig_spec`.
    """
    base = load_spec(profile.base_spec)
    rig = rig_spec(base, profile)
    values = {f"links.{old.name}.flexural_stiffness_nm2": new.flexural_stiffness_nm2
              for old, new in zip(base.links, rig.links)
              if new.flexural_stiffness_nm2 != old.flexural_stiffness_nm2}
    values.update({f"joints.{name}": getattr(rig, name) for name in ("mass_b_kg", "mass_c_kg")
                   if getattr(rig, name) != getattr(base, name)})
    for key, field in (("coulomb_friction_nm", "coulomb_nm"),
                       ("viscous_friction_nm_s_per_rad", "viscous_nm_s_per_rad"),
                       ("friction_smoothing_rad_per_s", "smoothing_rad_per_s")):
        if getattr(rig.motor_friction, field) != getattr(base.motor_friction, field):
            values[f"motor.{key}"] = getattr(rig.motor_friction, field)
    text = profile.base_spec.read_text(encoding="utf-8")
    return edited_spec_text(text, values, f"rig profile {profile.name}", digits=None)


def with_ej_scaled(spec: LinkageSpec, scales: tuple[float, float, float]) -> LinkageSpec:
    """A copy of ``spec`` with the EJ of crank, coupler, follower multiplied by ``scales``."""
    return replace(spec, **{link.name: replace(link, flexural_stiffness_nm2=(
        link.flexural_stiffness_nm2 * s)) for link, s in zip(spec.links, scales)})


def motor_friction(profile: RigProfile) -> MotorFriction:
    """The drive's shaft friction of ``profile`` in the one friction law
    (:func:`model_builder.friction.friction_torque_nm`: ``-(Tc tanh(w / w_s) + b w)``)."""
    return MotorFriction(profile.coulomb_friction_nm, profile.viscous_friction_nm_s_per_rad,
                         profile.friction_smoothing_rad_per_s)
