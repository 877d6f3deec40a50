"""Rigid four-bar kinematics: assembly, link angles, sensitivity coefficients.

Frame: A (crank pivot) at the origin, x horizontal, y up, gravity along -y, angles
counter-clockwise from +x.  The crank runs A->B, the coupler B->C, the follower D->C; each link's
angle is the direction of that vector.  The generalized coordinate of the ERLS is the crank angle
``q`` (section 2.1 of [Trevisani 2003]).

The scalar kernels (:func:`closure_angles`, :func:`closure_trig`, :func:`closure_derivatives`,
:func:`closure_rates`, :func:`point_rates`, :func:`point_rates_trig`) are numba-compiled so
that the ERLS kernels can call them from compiled code; they take the plain floats of
:attr:`FourBarGeometry.params` and trust them.  The other functions wrap them with checked
arguments.  This module knows geometry only; the masses are in
:mod:`model_builder.rigid`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from model_builder.errors import AssemblyError
from model_builder.jit import njit

CRANK, COUPLER, FOLLOWER = 0, 1, 2
LINK_NAMES = ("crank", "coupler", "follower")


@dataclass(frozen=True)
class FourBarGeometry:
    """Lengths (m), ground pivot D (m, with A at the origin) and assembly branch.

    ``branch = +1`` puts C on the left of the directed line B->D (counter-clockwise side),
    ``-1`` on the right.
    """

    crank_m: float
    coupler_m: float
    follower_m: float
    pivot_d_m: tuple[float, float]
    branch: int

    @property
    def params(self) -> tuple[float, float, float, float, float, float]:
        """``(l1, l2, l3, xD, yD, branch)`` as plain floats for the compiled kernels."""
        return (self.crank_m, self.coupler_m, self.follower_m,
                self.pivot_d_m[0], self.pivot_d_m[1], float(self.branch))


@njit
def closure_angles(q, l1, l2, l3, xd, yd, branch):
    """Link angles (theta1, theta2, theta3) in rad at crank angle q; NaN when it cannot close."""
    xb = l1 * math.cos(q)
    yb = l1 * math.sin(q)
    dx = xd - xb
    dy = yd - yb
    d = math.sqrt(dx * dx + dy * dy)
    a = (l2 * l2 - l3 * l3 + d * d) / (2.0 * d)
    h2 = l2 * l2 - a * a
    if h2 < 0.0:
        return q, math.nan, math.nan
    h = math.sqrt(h2)
    ex = dx / d
    ey = dy / d
    xc = xb + a * ex - branch * h * ey
    yc = yb + a * ey + branch * h * ex
    return q, math.atan2(yc - yb, xc - xb), math.atan2(yc - yd, xc - xd)


@njit
def closure_rates(q, l1, l2, l3, xd, yd, branch):
    """Link angles and their first and second derivatives with respect to q.

    Returns three 3-tuples: theta (rad), dtheta/dq (-), d2theta/dq2 (1/rad), from
    differentiating the loop closure B + l2 e2 = D + l3 e3 once and twice (no allocation: the
    sensors call this every tick; the ERLS step calls its two parts at every Newton iteration,
    keeping the cosines and sines).
    """
    th, c, s = closure_trig(q, l1, l2, l3, xd, yd, branch)
    return th, *closure_derivatives(c, s, l1, l2, l3)


@njit
def closure_trig(q, l1, l2, l3, xd, yd, branch):
    """Link angles (rad) at crank angle q with their cosines and sines, three 3-tuples."""
    th = closure_angles(q, l1, l2, l3, xd, yd, branch)
    return (th, (math.cos(th[0]), math.cos(th[1]), math.cos(th[2])),
            (math.sin(th[0]), math.sin(th[1]), math.sin(th[2])))


@njit
def closure_derivatives(c, s, l1, l2, l3):
    """dtheta/dq (-) and d2theta/dq2 (1/rad) of the link angles, two 3-tuples, from their
    cosines ``c`` and sines ``s`` (:func:`closure_trig`)."""
    c1, s1, c2, s2, c3, s3 = c[0], s[0], c[1], s[1], c[2], s[2]
    # [l2 n2, -l3 n3] [w2, w3]^T = rhs, n = (-sin, cos); det = l2 l3 sin(theta2 - theta3)
    det = l2 * l3 * (s2 * c3 - c2 * s3)
    a11, a12, a21, a22 = -l2 * s2, l3 * s3, l2 * c2, -l3 * c3
    rx, ry = l1 * s1, -l1 * c1
    w2 = (rx * a22 - a12 * ry) / det
    w3 = (a11 * ry - a21 * rx) / det
    rx = l1 * c1 + l2 * w2 * w2 * c2 - l3 * w3 * w3 * c3
    ry = l1 * s1 + l2 * w2 * w2 * s2 - l3 * w3 * w3 * s3
    return (1.0, w2, w3), (0.0, (rx * a22 - a12 * ry) / det, (a11 * ry - a21 * rx) / det)


@njit
def point_rates(link, s, l1, l2, l3, xd, yd, th, d1, d2):
    """ERLS position, sensitivity dr/dq and d2r/dq2 of the point at fraction s of a link.

    Returns ``(x, y, sx, sy, dsx, dsy)`` in m, m/rad, m/rad^2 (eqs. (3)-(5)).
    """
    return point_rates_trig(link, s, l1, l2, l3, xd, yd,
                            (math.cos(th[0]), math.cos(th[1]), math.cos(th[2])),
                            (math.sin(th[0]), math.sin(th[1]), math.sin(th[2])), d1, d2)


@njit
def point_rates_trig(link, s, l1, l2, l3, xd, yd, c, sn, d1, d2):
    """:func:`point_rates` from the link angles' cosines ``c`` and sines ``sn``
    (:func:`closure_trig`): the one writing of eqs. (3)-(5) for a link point."""
    if link == 0:
        x0, y0, sx0, sy0, dsx0, dsy0 = 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
        length = l1
    elif link == 1:
        x0, y0 = l1 * c[0], l1 * sn[0]
        sx0, sy0 = -l1 * sn[0], l1 * c[0]
        dsx0, dsy0 = -l1 * c[0], -l1 * sn[0]
        length = l2
    else:
        x0, y0, sx0, sy0, dsx0, dsy0 = xd, yd, 0.0, 0.0, 0.0, 0.0
        length = l3
    cl, sl = c[link], sn[link]
    w, dw = d1[link], d2[link]
    r = s * length
    return (x0 + r * cl, y0 + r * sl,
            sx0 - r * w * sl, sy0 + r * w * cl,
            dsx0 + r * (-dw * sl - w * w * cl), dsy0 + r * (dw * cl - w * w * sl))


def can_assemble(geom: FourBarGeometry, q_rad: float) -> bool:
    """Whether the rigid linkage closes at crank angle ``q_rad`` on the geometry's branch."""
    return bool(np.isfinite(closure_angles(float(q_rad), *geom.params)[1]))


def link_angles(geom: FourBarGeometry, q_rad: float) -> np.ndarray:
    """Angles (rad) of crank, coupler, follower at crank angle ``q_rad``.

    Raises
    ------
    AssemblyError
        If the linkage cannot close at ``q_rad``.
    """
    th = np.array(closure_angles(float(q_rad), *geom.params))
    if not np.all(np.isfinite(th)):
        raise AssemblyError(f"the linkage cannot assemble at crank angle "
                            f"{math.degrees(q_rad):.3f} deg")
    return th


def angle_rates(geom: FourBarGeometry, q_rad: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Link angles (rad) and their derivatives d/dq (-) and d2/dq2 (1/rad), shape (3,) each."""
    link_angles(geom, q_rad)
    return tuple(np.array(v) for v in closure_rates(float(q_rad), *geom.params))


@dataclass(frozen=True)
class Pose:
    """Rigid pose at crank angle ``q_rad``: joint positions (m) and link angles (rad)."""

    q_rad: float
    theta_rad: np.ndarray
    a_m: np.ndarray
    b_m: np.ndarray
    c_m: np.ndarray
    d_m: np.ndarray


def pose(geom: FourBarGeometry, q_rad: float) -> Pose:
    """Assemble the rigid four-bar at crank angle ``q_rad`` on the geometry's branch."""
    th = link_angles(geom, q_rad)
    b = geom.crank_m * np.array([math.cos(th[0]), math.sin(th[0])])
    c = b + geom.coupler_m * np.array([math.cos(th[1]), math.sin(th[1])])
    return Pose(float(q_rad), th, np.zeros(2), b, c, np.asarray(geom.pivot_d_m, dtype=float))


def point_sensitivity(geom: FourBarGeometry, q_rad: float, link: int, s: float
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Position r (m), sensitivity S = dr/dq (m/rad) and dS/dq (m/rad^2) of a link point.

    ``link`` is 0 (crank), 1 (coupler) or 2 (follower); ``s`` is the fraction of the link's
    length from its first joint (A, B, D respectively).  Eqs. (3)-(5) of [Trevisani 2003].
    """
    th, d1, d2 = angle_rates(geom, q_rad)
    l1, l2, l3, xd, yd, _ = geom.params
    x, y, sx, sy, dsx, dsy = point_rates(link, float(s), l1, l2, l3, xd, yd, th, d1, d2)
    return np.array([x, y]), np.array([sx, sy]), np.array([dsx, dsy])


def dx_c_dq(geom: FourBarGeometry, q_rad: float) -> float:
    """Horizontal velocity ratio of joint C, dx_C/dq (m/rad).

    The ERLS zeroes the horizontal elastic displacement at C (section 3), which is a valid
    definition only where this ratio does not vanish.
    """
    return float(point_sensitivity(geom, q_rad, FOLLOWER, 1.0)[1][0])
