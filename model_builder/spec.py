"""The linkage specification: one frozen description that feeds every plant.

A :class:`LinkageSpec` is loaded from TOML (``model_builder/linkages/trevisani2003.toml`` is the
prototype of [Trevisani 2003], Table 1).  Loading checks every field once, at the boundary, and
raises :class:`~model_builder.errors.SpecError` naming the field and the problem; the rest of the
code trusts a spec it is given.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from model_builder.errors import ArgumentError, SpecError
from model_builder.friction import MotorFriction
from model_builder.kinematics import FourBarGeometry, can_assemble, dx_c_dq
from model_builder.link_mesh import check_mesh
from model_builder.spec_text import DEFAULT_SPEC_PATH
from model_builder.tables import TableReader, read_table, read_toml

# Tables other packages read from the same file (controller gains, rig signal chain).
FOREIGN_TABLES = ("controller", "signals", "monitor")
LINKAGE_TABLES = ("name", "description", "ground", "links", "joints", "damping", "gravity",
                  "sensors", "operating_range", "mesh", "motor")
MAX_MODAL_MODES = 12
"""Most vibration modes the modal ERLS twin takes (``[mesh] erls_modal_modes``; its default,
measured, is the built-in spec's: docs/architecture.md, "The modal ERLS twin")."""


@dataclass(frozen=True)
class LinkSpec:
    """One flexible link: a straight uniform beam (SI units)."""

    name: str
    length_m: float
    mass_kg: float
    flexural_stiffness_nm2: float
    axial_stiffness_n: float

    @property
    def mass_per_length_kg_per_m(self) -> float:
        return self.mass_kg / self.length_m


@dataclass(frozen=True)
class LinkageSpec:
    """The flexible four-bar of [Trevisani 2003] (Table 1 and section 3), SI units.

    Attributes
    ----------
    ground_length_m, ground_angle_rad
        The rigid ground link A->D: length and direction of D seen from A.
    branch
        Assembly branch, +1 or -1 (see :class:`~model_builder.kinematics.FourBarGeometry`).
    crank, coupler, follower
        The three flexible links.
    mass_b_kg, mass_c_kg
        Lumped masses of the bearings at B and C.
    inertia_a_kgm2, inertia_d_kgm2
        Concentrated inertias at A (rotor, brake, wheel, collar) and D.
    rayleigh_mass_1_per_s, rayleigh_stiffness_s
        Rayleigh coefficients beta and gamma of eq. (21).
    gravity_m_per_s2
        Gravity acceleration, along -y (the linkage moves in a vertical plane).
    gauge_fractions
        Strain-gauge stations as fractions of each link from its first joint (A, B, D).
    alpha_range_rad
        Crank-angle range of the intended motion; the spec is checked to assemble, and the ERLS
        definition to be non-singular, over it.
    erls_mesh, exudyn_mesh
        Elements per link (crank, coupler, follower) for each engine.
    erls_modal_modes : int
        Vibration modes of the modal ERLS twin (``--model erls-modal``), reduced from the ERLS
        on ``erls_mesh``; four static shapes come on top.
    motor_friction : MotorFriction
        Friction on the motor shaft at A (the ``[motor]`` table; the built-in spec's, none as
        in the paper's model, where a spec leaves it out).  The ERLS plant adds it to the
        torque it is given.
    source
        Where the spec was loaded from.
    """

    name: str
    ground_length_m: float
    ground_angle_rad: float
    branch: int
    crank: LinkSpec
    coupler: LinkSpec
    follower: LinkSpec
    mass_b_kg: float
    mass_c_kg: float
    inertia_a_kgm2: float
    inertia_d_kgm2: float
    rayleigh_mass_1_per_s: float
    rayleigh_stiffness_s: float
    gravity_m_per_s2: float
    gauge_fractions: tuple[float, float, float]
    alpha_range_rad: tuple[float, float]
    erls_mesh: tuple[int, int, int]
    exudyn_mesh: tuple[int, int, int]
    motor_friction: MotorFriction
    erls_modal_modes: int
    source: str = "<memory>"

    @property
    def links(self) -> tuple[LinkSpec, LinkSpec, LinkSpec]:
        return (self.crank, self.coupler, self.follower)

    @property
    def pivot_d_m(self) -> tuple[float, float]:
        """Position of the ground pivot D (m), A at the origin."""
        return (self.ground_length_m * math.cos(self.ground_angle_rad),
                self.ground_length_m * math.sin(self.ground_angle_rad))

    @property
    def geometry(self) -> FourBarGeometry:
        return FourBarGeometry(self.crank.length_m, self.coupler.length_m,
                               self.follower.length_m, self.pivot_d_m, self.branch)

    def with_stiffness_scaled(self, factor: float) -> LinkageSpec:
        """A copy with EJ and EA of every link multiplied by ``factor`` (rigid-link limit)."""
        links = {lk.name: replace(lk, flexural_stiffness_nm2=lk.flexural_stiffness_nm2 * factor,
                                  axial_stiffness_n=lk.axial_stiffness_n * factor)
                 for lk in self.links}
        return replace(self, **links)

    def without_damping(self) -> LinkageSpec:
        return replace(self, rayleigh_mass_1_per_s=0.0, rayleigh_stiffness_s=0.0)


@functools.cache
def _builtin_tables() -> tuple[dict[str, Any], str]:
    return read_toml(DEFAULT_SPEC_PATH)


def builtin_table(name: str) -> TableReader:
    """The built-in spec's table ``name`` (dotted for a sub-table, ``"monitor.observer"``).

    The built-in spec (:data:`DEFAULT_SPEC_PATH`, the paper's prototype) is the one source of
    every default: a table, or a field of an optional table, that a spec leaves out is read
    from here (:class:`~model_builder.tables.TableReader` ``defaults``).
    """
    data, source = _builtin_tables()
    reader = TableReader(data, "", source)
    for part in name.split("."):
        reader = reader.sub(part)
    return reader


def optional_table(top: TableReader, name: str) -> TableReader:
    """The reader of ``top``'s table ``name`` (empty when left out) whose missing fields are
    the built-in spec's."""
    table = top.table.get(name, {})
    return TableReader(table, top.name(name), top.source, defaults=builtin_table(name))


def load_spec(path: str | Path | None = None) -> LinkageSpec:
    """Load and check a linkage spec from TOML (default: the Trevisani 2003 prototype).

    Raises
    ------
    SpecError
        Naming the first wrong field: missing, unknown, wrong type, out of range, or a linkage
        that cannot assemble (or whose ERLS is singular) over its crank-angle range.
    """
    data, source = read_toml(path if path is not None else DEFAULT_SPEC_PATH)
    return spec_from_dict(data, source)


def spec_from_dict(data: dict[str, Any], source: str = "<memory>") -> LinkageSpec:
    """Build a checked :class:`LinkageSpec` from the parsed TOML tables (see :func:`load_spec`)."""
    top = TableReader(data, "", source)
    top.only([*LINKAGE_TABLES, *FOREIGN_TABLES])
    ground = top.sub("ground", ["length_m", "pivot_angle_deg", "branch"])
    link_tables = top.sub("links", ["crank", "coupler", "follower"])
    links = []
    for name in ("crank", "coupler", "follower"):
        r = link_tables.sub(name, ["length_m", "mass_kg", "flexural_stiffness_nm2",
                                   "axial_stiffness_n"])
        links.append(LinkSpec(name, r.number("length_m", positive=True),
                              r.number("mass_kg", positive=True),
                              r.number("flexural_stiffness_nm2", positive=True),
                              r.number("axial_stiffness_n", positive=True)))
    joints = top.sub("joints", ["mass_b_kg", "mass_c_kg", "inertia_a_kgm2", "inertia_d_kgm2"])
    damping = top.sub("damping", ["mass_proportional_1_per_s", "stiffness_proportional_s"])
    gravity = top.sub("gravity", ["g_m_per_s2"])
    sensors = top.sub("sensors", ["crank_gauge_fraction", "coupler_gauge_fraction",
                                  "follower_gauge_fraction"])
    operating = top.sub("operating_range", ["alpha_min_deg", "alpha_max_deg"])
    mesh = top.sub("mesh", ["erls_elements", "exudyn_elements", "erls_modal_modes"])
    branch = ground.value("branch", int)
    if branch not in (1, -1):
        raise ground.error("branch", f"expected +1 or -1, got {branch}")
    alpha_min = operating.number("alpha_min_deg", minimum=-180.0, maximum=180.0)
    alpha_max = operating.number("alpha_max_deg", minimum=-180.0, maximum=180.0)
    if not alpha_min <= alpha_max:
        raise operating.error("alpha_max_deg",
                              f"expected >= alpha_min_deg ({alpha_min}), got {alpha_max}")
    spec = LinkageSpec(
        name=top.value("name", str),
        ground_length_m=ground.number("length_m", positive=True),
        ground_angle_rad=math.radians(ground.number("pivot_angle_deg")),
        branch=branch,
        crank=links[0], coupler=links[1], follower=links[2],
        mass_b_kg=joints.number("mass_b_kg", minimum=0.0),
        mass_c_kg=joints.number("mass_c_kg", minimum=0.0),
        inertia_a_kgm2=joints.number("inertia_a_kgm2", minimum=0.0),
        inertia_d_kgm2=joints.number("inertia_d_kgm2", minimum=0.0),
        rayleigh_mass_1_per_s=damping.number("mass_proportional_1_per_s", minimum=0.0),
        rayleigh_stiffness_s=damping.number("stiffness_proportional_s", minimum=0.0),
        gravity_m_per_s2=gravity.number("g_m_per_s2", minimum=0.0),
        gauge_fractions=tuple(sensors.fraction(f"{n}_gauge_fraction")
                              for n in ("crank", "coupler", "follower")),
        alpha_range_rad=(math.radians(alpha_min), math.radians(alpha_max)),
        erls_mesh=_mesh(mesh, "erls_elements"),
        exudyn_mesh=_mesh(mesh, "exudyn_elements"),
        motor_friction=_motor_friction(top),
        erls_modal_modes=_modal_modes(mesh),
        source=source,
    )
    if not spec.motor_friction.is_zero and spec.inertia_a_kgm2 == 0.0:
        raise SpecError("motor", "expected a hub inertia joints.inertia_a_kgm2 > 0 for motor "
                        "friction (its once-per-interval sampling is bounded by it), got 0",
                        source)
    check_assembly(spec)
    return spec


def _motor_friction(top: TableReader) -> MotorFriction:
    """The ``[motor]`` table: every field optional, the built-in spec's (no friction) if left
    out."""
    return read_table(MotorFriction, optional_table(top, "motor"))


def _modal_modes(mesh: TableReader) -> int:
    """``[mesh] erls_modal_modes``, the built-in spec's where a spec leaves it out."""
    reader = TableReader(mesh.table, mesh.prefix, mesh.source, defaults=builtin_table("mesh"))
    return reader.read("integer", "erls_modal_modes", minimum=1, maximum=MAX_MODAL_MODES)


def _mesh(table: TableReader, key: str) -> tuple[int, int, int]:
    counts = table.mesh(key)
    try:
        return check_mesh(counts, table.name(key))
    except ArgumentError as exc:
        raise table.error(key, exc.problem) from None


def check_assembly(spec: LinkageSpec, n_samples: int = 181) -> None:
    """Check that the rigid linkage closes, and the ERLS is regular, over ``alpha_range_rad``.

    The ERLS of section 3 zeroes the horizontal elastic displacement at C; that is a valid
    definition only where dx_C/dq does not vanish (eq. (7) non-singular).
    """
    geom = spec.geometry
    lo, hi = spec.alpha_range_rad
    qs = np.linspace(lo, hi, n_samples)
    for q in qs:
        if not can_assemble(geom, q):
            xb, yb = geom.crank_m * math.cos(q), geom.crank_m * math.sin(q)
            bd = math.hypot(geom.pivot_d_m[0] - xb, geom.pivot_d_m[1] - yb)
            l2, l3 = geom.coupler_m, geom.follower_m
            raise SpecError(
                "links", f"the linkage cannot assemble at alpha = {math.degrees(q):.2f} deg: "
                f"|BD| = {bd:.4f} m is outside [|l2 - l3|, l2 + l3] = "
                f"[{abs(l2 - l3):.4f}, {l2 + l3:.4f}] m", spec.source)
    rates = np.array([dx_c_dq(geom, q) for q in qs])
    if np.any(np.sign(rates) != np.sign(rates[0])) or np.min(np.abs(rates)) < 1e-3 * geom.crank_m:
        k = int(np.argmin(np.abs(rates)))
        raise SpecError(
            "ground", f"the ERLS is singular in the operating range: dx_C/dalpha = "
            f"{rates[k]:.2e} m/rad at alpha = {math.degrees(qs[k]):.2f} deg (the horizontal "
            f"displacement at C cannot be the zeroed DOF); choose another pivot or branch",
            spec.source)
