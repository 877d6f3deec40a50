"""Crank-angle references (rad) as functions of time (s): what the controller is asked to follow.

The rig's own controller (observe mode) and the host's follow the same references, so they are
written once, here.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

# Tolerance on t >= t_step against round-off in k * T (s).
TIME_EPS_S = 1e-9


@dataclass(frozen=True)
class StepReference:
    """``initial_rad`` until ``step_time_s``, then ``final_rad`` (the paper's experiment)."""

    initial_rad: float
    final_rad: float
    step_time_s: float

    def __call__(self, t_s: float) -> float:
        return self.final_rad if t_s >= self.step_time_s - TIME_EPS_S else self.initial_rad

    def samples(self, t_s: np.ndarray) -> np.ndarray:
        """The reference (rad) at every time of ``t_s`` (s), as the call gives it."""
        return np.where(t_s >= self.step_time_s - TIME_EPS_S, self.final_rad, self.initial_rad)


@dataclass(frozen=True)
class BackAndForth:
    """``initial_rad`` until ``first_step_s``, then ``final_rad`` and back every ``hold_s``:
    the paper's step, repeated (the lockstep run's reference)."""

    initial_rad: float
    final_rad: float
    first_step_s: float
    hold_s: float = 2.0

    def __call__(self, t_s: float) -> float:
        if t_s < self.first_step_s - TIME_EPS_S:
            return self.initial_rad
        n = math.floor((t_s - self.first_step_s + TIME_EPS_S) / self.hold_s)
        return self.final_rad if n % 2 == 0 else self.initial_rad

    def samples(self, t_s: np.ndarray) -> np.ndarray:
        """The reference (rad) at every time of ``t_s`` (s), as the call gives it."""
        n = np.floor((t_s - self.first_step_s + TIME_EPS_S) / self.hold_s)
        return np.where((t_s >= self.first_step_s - TIME_EPS_S) & (n % 2 == 0),
                        self.final_rad, self.initial_rad)


@dataclass(frozen=True)
class Staircase:
    """``initial_rad`` until ``times_s[0]``, then ``angles_rad[i]`` from ``times_s[i]`` on: a
    sequence of steps between poses (the commissioning excitation of ``twin commission``).

    ``times_s`` must increase; both tuples have one entry per step.
    """

    initial_rad: float
    times_s: tuple[float, ...]
    angles_rad: tuple[float, ...]

    def __call__(self, t_s: float) -> float:
        angle = self.initial_rad
        for time_s, step_rad in zip(self.times_s, self.angles_rad):
            if t_s < time_s - TIME_EPS_S:
                break
            angle = step_rad
        return angle

    def samples(self, t_s: np.ndarray) -> np.ndarray:
        """The reference (rad) at every time of ``t_s`` (s), as the call gives it."""
        out = np.full(np.shape(t_s), self.initial_rad)
        for time_s, step_rad in zip(self.times_s, self.angles_rad):
            out[t_s >= time_s - TIME_EPS_S] = step_rad
        return out


def sampled(reference, t_s: np.ndarray) -> np.ndarray:
    """Any reference -- a callable of time (s) giving rad -- at every time of ``t_s``: by its
    ``samples`` method where it has one (the references above), else call by call."""
    samples = getattr(reference, "samples", None)
    if samples is not None:
        return np.asarray(samples(t_s), dtype=float)
    return np.array([reference(t) for t in t_s.tolist()], dtype=float)
