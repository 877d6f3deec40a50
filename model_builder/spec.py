"""The linkage specification: one frozen description that feeds every plant.

A :class:`LinkageSpec` is loaded from TOML (``model_builder/linkages/trevisani2003.toml`` is the
prototype of [Trevisani 2003], Table 1).  Loading checks every field once, at the boundary, and
raises :class:`~model_builder.errors.SpecError` naming the field and the problem; the rest of the
code trusts a spec it is given.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from model_builder.errors import SpecError
from model_builder.kinematics import FourBarGeometry, _angles, dx_c_dq

LINKAGES_DIR = Path(__file__).parent / "linkages"
DEFAULT_SPEC_PATH = LINKAGES_DIR / "trevisani2003.toml"

# Tables other packages read from the same file (controller gains, rig signal chain).
FOREIGN_TABLES = ("controller", "signals")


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

    def with_mesh(self, erls: tuple[int, int, int] | None = None,
                  exudyn: tuple[int, int, int] | None = None) -> LinkageSpec:
        """A copy with another mesh for either engine."""
        return replace(self, erls_mesh=tuple(erls) if erls else self.erls_mesh,
                       exudyn_mesh=tuple(exudyn) if exudyn else self.exudyn_mesh)

    def with_stiffness_scaled(self, factor: float) -> LinkageSpec:
        """A copy with EJ and EA of every link multiplied by ``factor`` (rigid-link limit)."""
        links = {lk.name: replace(lk, flexural_stiffness_nm2=lk.flexural_stiffness_nm2 * factor,
                                  axial_stiffness_n=lk.axial_stiffness_n * factor)
                 for lk in self.links}
        return replace(self, **links)

    def without_damping(self) -> LinkageSpec:
        return replace(self, rayleigh_mass_1_per_s=0.0, rayleigh_stiffness_s=0.0)


def load_spec(path: str | Path | None = None) -> LinkageSpec:
    """Load and check a linkage spec from TOML (default: the Trevisani 2003 prototype).

    Raises
    ------
    SpecError
        Naming the first wrong field: missing, unknown, wrong type, out of range, or a linkage
        that cannot assemble (or whose ERLS is singular) over its crank-angle range.
    """
    path = Path(path) if path is not None else DEFAULT_SPEC_PATH
    source = str(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise SpecError("<file>", f"cannot read the spec file ({exc.strerror})", source) from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise SpecError("<file>", f"not valid TOML ({exc})", source) from None
    return spec_from_dict(data, source)


def spec_from_dict(data: dict[str, Any], source: str = "<memory>") -> LinkageSpec:
    """Build a checked :class:`LinkageSpec` from the parsed TOML tables (see :func:`load_spec`)."""
    r = _Reader(data, source)
    r.only("", ["name", "description", "ground", "links", "joints", "damping", "gravity",
                "sensors", "operating_range", "mesh", *FOREIGN_TABLES])
    r.only("ground", ["length_m", "pivot_angle_deg", "branch"])
    r.only("links", ["crank", "coupler", "follower"])
    links = []
    for name in ("crank", "coupler", "follower"):
        t = f"links.{name}"
        r.only(t, ["length_m", "mass_kg", "flexural_stiffness_nm2", "axial_stiffness_n"])
        links.append(LinkSpec(name, r.positive(f"{t}.length_m"), r.positive(f"{t}.mass_kg"),
                              r.positive(f"{t}.flexural_stiffness_nm2"),
                              r.positive(f"{t}.axial_stiffness_n")))
    r.only("joints", ["mass_b_kg", "mass_c_kg", "inertia_a_kgm2", "inertia_d_kgm2"])
    r.only("damping", ["mass_proportional_1_per_s", "stiffness_proportional_s"])
    r.only("gravity", ["g_m_per_s2"])
    r.only("sensors", ["crank_gauge_fraction", "coupler_gauge_fraction",
                       "follower_gauge_fraction"])
    r.only("operating_range", ["alpha_min_deg", "alpha_max_deg"])
    r.only("mesh", ["erls_elements", "exudyn_elements"])
    branch = r.value("ground.branch", int)
    if branch not in (1, -1):
        raise SpecError("ground.branch", f"expected +1 or -1, got {branch}", source)
    alpha_min = r.number("operating_range.alpha_min_deg")
    alpha_max = r.number("operating_range.alpha_max_deg")
    if not alpha_min <= alpha_max:
        raise SpecError("operating_range.alpha_max_deg",
                        f"expected >= alpha_min_deg ({alpha_min}), got {alpha_max}", source)
    spec = LinkageSpec(
        name=r.value("name", str),
        ground_length_m=r.positive("ground.length_m"),
        ground_angle_rad=math.radians(r.number("ground.pivot_angle_deg")),
        branch=branch,
        crank=links[0], coupler=links[1], follower=links[2],
        mass_b_kg=r.non_negative("joints.mass_b_kg"),
        mass_c_kg=r.non_negative("joints.mass_c_kg"),
        inertia_a_kgm2=r.non_negative("joints.inertia_a_kgm2"),
        inertia_d_kgm2=r.non_negative("joints.inertia_d_kgm2"),
        rayleigh_mass_1_per_s=r.non_negative("damping.mass_proportional_1_per_s"),
        rayleigh_stiffness_s=r.non_negative("damping.stiffness_proportional_s"),
        gravity_m_per_s2=r.non_negative("gravity.g_m_per_s2"),
        gauge_fractions=tuple(r.fraction(f"sensors.{n}_gauge_fraction")
                              for n in ("crank", "coupler", "follower")),
        alpha_range_rad=(math.radians(alpha_min), math.radians(alpha_max)),
        erls_mesh=r.mesh("mesh.erls_elements"),
        exudyn_mesh=r.mesh("mesh.exudyn_elements"),
        source=source,
    )
    check_assembly(spec)
    return spec


def check_assembly(spec: LinkageSpec, n_samples: int = 181) -> None:
    """Check that the rigid linkage closes, and the ERLS is regular, over ``alpha_range_rad``.

    The ERLS of section 3 zeroes the horizontal elastic displacement at C; that is a valid
    definition only where dx_C/dq does not vanish (eq. (7) non-singular).
    """
    geom = spec.geometry
    lo, hi = spec.alpha_range_rad
    qs = np.linspace(lo, hi, n_samples)
    for q in qs:
        if not np.isfinite(_angles(q, *geom.params)[1]):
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


class _Reader:
    """Typed access to nested TOML tables by dotted name, raising SpecError on misuse."""

    def __init__(self, data: dict[str, Any], source: str) -> None:
        self.data = data
        self.source = source

    def _get(self, dotted: str) -> Any:
        node: Any = self.data
        for part in dotted.split("."):
            if not isinstance(node, dict) or part not in node:
                raise SpecError(dotted, "is missing", self.source)
            node = node[part]
        return node

    def only(self, table: str, allowed: list[str]) -> None:
        node = self._get(table) if table else self.data
        if not isinstance(node, dict):
            raise SpecError(table, f"expected a table, got {type(node).__name__}", self.source)
        for key in node:
            if key not in allowed:
                name = f"{table}.{key}" if table else key
                raise SpecError(name, f"unknown field (expected one of: {', '.join(allowed)})",
                                self.source)

    def value(self, dotted: str, kind: type) -> Any:
        v = self._get(dotted)
        if kind is int and isinstance(v, bool) or not isinstance(v, kind):
            raise SpecError(dotted, f"expected {kind.__name__}, got {type(v).__name__} {v!r}",
                            self.source)
        return v

    def number(self, dotted: str) -> float:
        v = self._get(dotted)
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise SpecError(dotted, f"expected a finite number, got {type(v).__name__} {v!r}",
                            self.source)
        return float(v)

    def positive(self, dotted: str) -> float:
        v = self.number(dotted)
        if v <= 0.0:
            raise SpecError(dotted, f"expected a positive number, got {v!r}", self.source)
        return v

    def non_negative(self, dotted: str) -> float:
        v = self.number(dotted)
        if v < 0.0:
            raise SpecError(dotted, f"expected a number >= 0, got {v!r}", self.source)
        return v

    def fraction(self, dotted: str) -> float:
        v = self.number(dotted)
        if not 0.0 <= v <= 1.0:
            raise SpecError(dotted, f"expected a fraction in [0, 1], got {v!r}", self.source)
        return v

    def mesh(self, dotted: str) -> tuple[int, int, int]:
        v = self._get(dotted)
        if (not isinstance(v, list) or len(v) != 3
                or not all(isinstance(n, int) and not isinstance(n, bool) and n >= 1 for n in v)):
            raise SpecError(dotted, "expected three element counts >= 1 (crank, coupler, "
                            f"follower), got {v!r}", self.source)
        return (v[0], v[1], v[2])
