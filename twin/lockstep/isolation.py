"""Isolation: which cause a pattern of residual shifts points to (structured residuals).

Once a detector has fired, the shift of every residual over the evidence window (against its
expected value, :mod:`twin.lockstep.baseline`) is measured in units of its noise, ``z``; the
pattern names the cause, in this order:

=================================================  ============================  =============
pattern                                            cause, where                  estimate
=================================================  ============================  =============
the torque disturbance alone                       ``actuator``, drive           torque gain
the crank angle and C1 one way, d the other        ``stiffness``, crank          EJ factor
the crank angle and C1 one way, d with them or     ``load``, tip                 the torque
  hardly moved
C3 alone, as the follower's bending would move     ``stiffness``, follower       EJ factor
  (EJ within +-25 %)
C3 alone by more, or C1 alone                      ``sensor``, that gauge        the offset
the crank angle alone                              ``model``, crank angle alone
anything else                                      ``model``, several channels
=================================================  ============================  =============

Why these patterns (measured on the emulator, the twin on the rig's spec): a drive whose gain
drops by 10 % leaves the angle and the gauges where they were (the controller's integral
restores the torque the links feel) and moves only ``d``, by the gain change times the
torque; a heavier tip sags the crank (alpha -1.5 sectors for +30 g), bends the crank more (C1
-5e-4 1/m) and takes more holding torque (d -0.02 N m): one sign; a softer crank sags and bends
it alike but needs *less* torque from the twin's point of view (d +0.05 N m for -7 %); a
softer follower bends more at C3 alone, by the fraction 1 / EJ factor - 1 of its static
curvature (the crank and the drive do not notice).  So C1 alone is its gauge, never the crank.
A link's EJ follows from its modulus and section: a change beyond 25 % is not a stiffness fault
a rig shows (and not what a calibration could miss), so a larger shift of C3 alone is its
sensor.
"""

from __future__ import annotations

import math

import numpy as np

STIFFNESS_RANGE = (0.75, 1.25)
"""EJ factors a single-gauge shift may stand for: the rest is a sensor offset."""
SHOWN = 3.0
"""A residual has moved when it shifted this many noise levels."""
ALONG = 1.5
"""... and moves along with another when it shifted this many, with the pattern's sign."""
SIGNED = 0.5
"""The torque disturbance's sign tells a softer crank from a heavier tip from this many (a tip
mass at 45 deg hardly moves it)."""


def cause_of(shift: np.ndarray, z: np.ndarray, regressors: np.ndarray, torque_nm: float,
             torque_threshold_nm: float, gauge_response: np.ndarray = np.ones(2)
             ) -> tuple[str, str, str, dict]:
    """The cause of a pattern of shifts (see the module): ``(channel, cause, where,
    estimate)``.

    Parameters
    ----------
    shift : ndarray, shape (4,)
        Shift of alpha (sectors), C1, C3 (1/m), d (N m) over the evidence window.
    z : ndarray, shape (4,)
        The same in noise levels.
    regressors : ndarray, shape (4,)
        The reference model's regressors now (:class:`~twin.lockstep.baseline.Regressors`):
        holding torque, the twin's C1 and C3 (low-passed).
    torque_nm : float
        The torque the drive applied over the window (median, N m).
    torque_threshold_nm : float
        The least torque shift that is a drive's.
    gauge_response : ndarray, shape (2,)
        The share of a C1 and a C3 error their residuals keep (the rest absorbed by the twin's
        filter, :meth:`~twin.lockstep.observer.LockstepTwin.gauge_response`).
    """
    za, z1, z3, zd = np.abs(z)
    sign = np.sign(shift)
    if zd >= SHOWN and max(za, z1, z3) < SHOWN and abs(shift[3]) >= torque_threshold_nm:
        estimate = ({"torque_gain": 1.0 + shift[3] / torque_nm} if abs(torque_nm) > 0.1
                    else {"torque_offset_nm": float(shift[3])})
        return "torque", "actuator", "drive", estimate
    bent = max(za, z1) >= SHOWN and min(za, z1) >= ALONG and sign[0] == sign[1] != 0
    if bent and zd >= SIGNED and sign[3] == -sign[0]:
        return "C1", "stiffness", "crank", {
            "ej_factor": _ej_factor(shift[1] / gauge_response[0], regressors[1])}
    if bent:
        return ("torque" if zd >= z1 else "C1"), "load", "tip", {"torque_nm": float(shift[3])}
    gauges = {"C1": z1, "C3": z3}
    strongest = max(gauges, key=gauges.get)
    others = [v for k, v in (("alpha", za), *gauges.items()) if k != strongest]
    if gauges[strongest] >= SHOWN and max(others) < 0.5 * gauges[strongest]:
        j = 1 if strongest == "C1" else 2
        factor = _ej_factor(shift[j] / gauge_response[j - 1], regressors[j])
        if strongest == "C3" and STIFFNESS_RANGE[0] <= factor <= STIFFNESS_RANGE[1]:
            return strongest, "stiffness", "follower", {"ej_factor": factor}
        return strongest, "sensor", strongest, {"offset": float(shift[j])}
    if za >= SHOWN and max(z1, z3) < 0.5 * za:
        return "alpha", "model", "crank angle alone", {}
    channel = ("alpha", "C1", "C3", "torque")[int(np.argmax(np.abs(z)))]
    return channel, "model", "several channels", {}


def _ej_factor(shift: float, curvature: float) -> float:
    """The EJ factor a gauge's shift means at the twin's curvature there: the rig's curvature
    is (1 + shift / curvature) times the twin's (NaN at zero curvature)."""
    if not curvature:
        return math.nan
    ratio = shift / curvature
    return 1.0 / (1.0 + ratio) if ratio > -1.0 else math.inf
