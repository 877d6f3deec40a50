"""Rigid-link kinetostatics of a spec: where the weight acts, its potential, the holding torque.

The gravity compensator of section 4.3.1 of [Trevisani 2003] and the ERLS energy both use these,
so the mass distribution of the rigid linkage is written once, here.
"""

from __future__ import annotations

from model_builder.kinematics import COUPLER, CRANK, FOLLOWER, angle_rates, point_rates
from model_builder.spec import LinkageSpec


def weight_points(spec: LinkageSpec) -> tuple[tuple[int, float, float], ...]:
    """Where the weight of the rigid linkage acts: ``(link, fraction s, mass kg)`` per point.

    Uniform links (mass at mid-length) and the lumped masses at B and C; the inertias at A and D
    carry no weight offset.
    """
    return ((CRANK, 0.5, spec.crank.mass_kg), (COUPLER, 0.5, spec.coupler.mass_kg),
            (FOLLOWER, 0.5, spec.follower.mass_kg), (CRANK, 1.0, spec.mass_b_kg),
            (COUPLER, 1.0, spec.mass_c_kg))


def _weight_rates(spec: LinkageSpec, q_rad: float) -> list[tuple[float, float, float]]:
    """(mass kg, height y in m, dy/dq in m/rad) of every weight point at crank angle q."""
    geom = spec.geometry
    th, d1, d2 = angle_rates(geom, q_rad)
    l1, l2, l3, xd, yd, _ = geom.params
    out = []
    for link, s, mass in weight_points(spec):
        r = point_rates(link, s, l1, l2, l3, xd, yd, th, d1, d2)
        out.append((mass, r[1], r[3]))
    return out


def gravity_potential_j(spec: LinkageSpec, q_rad: float) -> float:
    """Gravity potential V (J) of the rigid linkage at crank angle q, zero at y = 0."""
    return spec.gravity_m_per_s2 * sum(m * y for m, y, _ in _weight_rates(spec, q_rad))


def gravity_torque_nm(spec: LinkageSpec, alpha_rad: float) -> float:
    """Rigid kinetostatic motor torque (N m, counter-clockwise) that holds the linkage at rest.

    tau_g = dV/dalpha with V of :func:`gravity_potential_j`: the gravity compensator of
    section 4.3.1.
    """
    return spec.gravity_m_per_s2 * sum(m * sy for m, _, sy in _weight_rates(spec, alpha_rad))
