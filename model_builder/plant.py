"""The Plant protocol and the Measurement every plant speaks (ERLS, Exudyn, the rig adapter).

The control loop sees only this: it resets a plant to a static equilibrium, then advances it one
zero-order-hold torque interval at a time and reads what the sensors would see.  Every plant
has the same status model (``unset`` -> ``running`` -> ``failed``) and counters;
:class:`SteppedPlant` implements it once, after scipy's ``OdeSolver``: the physics is delegated
to ``_reset_impl`` and ``_advance_impl``, and the status, the time and the counters move in one
place each -- :meth:`SteppedPlant.reset` starts them, :meth:`SteppedPlant._record` alone moves
them after a step.  :meth:`SteppedPlant.advance` is the door every plant has; a plant may open
others onto the same step (the ERLS plant's ``advance_signals``, the same step without a
:class:`Measurement`; its ``account`` and ``fail``, a step that a compiled loop took on the
plant's own arrays), each through :meth:`SteppedPlant._check_step` and
:meth:`SteppedPlant._record`.  Changing the state of a running plant (an observer's correction)
moves neither time nor counters; putting back a whole snapshot (the ERLS plant's ``restore``,
an FMU's state) puts back its time, counters and status with it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal, Protocol, runtime_checkable

import numpy as np

from model_builder.errors import ArgumentError, PlantStateError, SolverError, TwinError

PlantStatus = Literal["unset", "running", "failed"]


@dataclass(frozen=True, eq=False)
class Measurement:
    """What the sensors of the linkage see at one instant (SI units).

    Attributes
    ----------
    t_s : float
        Time since the last reset (s).
    alpha_rad : float
        Crank angle at joint A, alpha = q + elastic rotation at A (rad, counter-clockwise from +x).
    c1_per_m, c2_per_m, c3_per_m : float
        Link curvatures (1/m) at the gauge stations: crank 40 % from A, coupler and follower
        midpoints; positive when the link bends towards its counter-clockwise side (the local +y
        of the link directed A->B, B->C, D->C).
    link_points_m : tuple of ndarray
        Deformed positions (m) of points along crank, coupler, follower, each of shape (k, 2),
        for drawing.
    """

    t_s: float
    alpha_rad: float
    c1_per_m: float
    c2_per_m: float
    c3_per_m: float
    link_points_m: tuple[np.ndarray, ...] = field(default=())

    @property
    def curvatures_per_m(self) -> tuple[float, float, float]:
        return (self.c1_per_m, self.c2_per_m, self.c3_per_m)


@runtime_checkable
class Plant(Protocol):
    """A flexible four-bar that a discrete controller can drive.

    ``reset`` puts the plant at rest at static equilibrium with the crank at ``alpha0_rad`` under
    gravity (the motor holding it) and returns the measurement there; ``holding_torque_nm`` is the
    motor torque of that equilibrium.  ``advance`` holds ``torque_nm`` (N m, counter-clockwise on
    the crank) for ``dt_s`` seconds and returns the measurement at the end of the interval.

    ``status`` is ``"unset"`` before the first successful reset, ``"running"``, or ``"failed"``
    after a reset or step failed (``message`` says why; only a reset leaves that state);
    ``t_s`` is the time since the reset and ``n_steps`` the integration steps taken since then.
    """

    name: str
    status: PlantStatus
    message: str
    t_s: float
    n_steps: int

    @property
    def holding_torque_nm(self) -> float: ...

    def reset(self, alpha0_rad: float) -> Measurement: ...

    def advance(self, torque_nm: float, dt_s: float) -> Measurement: ...


class SteppedPlant:
    """The status model and argument checks of :class:`Plant`, written once.

    Subclasses implement ``_reset_impl(alpha0_rad) -> (Measurement, holding_torque_nm)`` and
    ``_advance_impl(torque_nm, dt_s) -> (measurement or None, n_steps_done, dt_done_s,
    message)``; a ``None`` measurement means the step failed after ``dt_done_s`` seconds.
    """

    name = "plant"

    def __init__(self) -> None:
        self.status: PlantStatus = "unset"
        self.message = ""
        self.t_s = 0.0
        self.n_steps = 0
        self._holding = math.nan

    @property
    def holding_torque_nm(self) -> float:
        """Motor torque (N m) holding the equilibrium of the last reset."""
        return self._holding

    def reset(self, alpha0_rad: float) -> Measurement:
        """Static equilibrium at measured crank angle ``alpha0_rad``, at rest, t = 0.

        Raises
        ------
        ArgumentError
            If ``alpha0_rad`` is not finite.
        TwinError
            Whatever the equilibrium raised (the plant is then ``failed``, not left on an old
            state).
        """
        if not math.isfinite(alpha0_rad):
            raise ArgumentError("alpha0_rad", f"expected a finite angle (rad), got {alpha0_rad!r}")
        self.status, self.message = "unset", ""
        try:
            measurement, holding = self._reset_impl(float(alpha0_rad))
        except TwinError as exc:
            self.status, self.message = "failed", f"reset failed: {exc}"
            raise
        self.t_s, self.n_steps, self._holding = 0.0, 0, float(holding)
        self.status = "running"
        return measurement

    def advance(self, torque_nm: float, dt_s: float) -> Measurement:
        """Hold ``torque_nm`` for ``dt_s`` (zero-order hold) and return the measurement.

        Raises
        ------
        PlantStateError
            If the plant was not reset or has failed.
        ArgumentError
            If ``torque_nm`` is not finite or ``dt_s`` not a positive finite interval.
        SolverError
            If the integration fails (the plant is then ``failed``; ``t_s`` is where it
            stopped).
        """
        self._check_step(torque_nm, dt_s)
        measurement, n_done, dt_done, message = self._advance_impl(float(torque_nm), float(dt_s))
        self._record(n_done, dt_done, failure=message if measurement is None else "")
        if measurement is None:
            raise SolverError(message)
        return measurement

    def _check_running(self) -> None:
        """Raise :class:`PlantStateError` unless the plant is ``running``."""
        if self.status != "running":
            raise PlantStateError(f"{self.name} plant is {self.status}: "
                                  f"{self.message or 'reset it first'}")

    def _check_step(self, torque_nm: float, dt_s: float) -> None:
        """The checks of every door that steps the plant (see :meth:`advance`)."""
        self._check_running()
        if not math.isfinite(torque_nm):
            raise ArgumentError("torque_nm", f"expected a finite torque (N m), got {torque_nm!r}")
        if not (math.isfinite(dt_s) and dt_s > 0.0):
            raise ArgumentError("dt_s", f"expected a positive interval (s), got {dt_s!r}")

    def _record(self, n_steps: int, dt_s: float, *, n_intervals: int = 1,
                failure: str = "") -> None:
        """The one place time, counters and status move after a step: ``n_intervals``
        intervals of ``dt_s`` (added one by one, as that many ticks would) and ``n_steps``
        integration steps were done; a ``failure`` message leaves the plant ``failed``."""
        for _ in range(n_intervals):
            self.t_s += dt_s
        self.n_steps += n_steps
        if failure:
            self.status, self.message = "failed", failure

    def _reset_impl(self, alpha0_rad: float) -> tuple[Measurement, float]:
        raise NotImplementedError

    def _advance_impl(self, torque_nm: float, dt_s: float
                      ) -> tuple[Measurement | None, int, float, str]:
        raise NotImplementedError


class CompiledPlant(SteppedPlant):
    """A :class:`SteppedPlant` advanced by one compiled tick writing into an output array: the
    doors every such plant (the ERLS, the modal ERLS) has, written once.

    Subclasses set ``_out`` (the tick's output) and ``_signal_slots`` (the slice of ``_out``
    holding alpha (rad), C1, C2, C3 (1/m)), and implement ``_integrate(torque_nm, dt_s) ->
    (success, steps done)``, ``step_size(dt_s)`` (s), ``_failure(steps done, step size) ->
    message`` and ``_link_points()`` (the link points of the state, or ``()``).
    """

    _out: np.ndarray
    _signal_slots: slice

    def _advance_impl(self, torque_nm: float, dt_s: float
                      ) -> tuple[Measurement | None, int, float, str]:
        ok, n_done = self._integrate(torque_nm, dt_s)
        if not ok:
            h = self.step_size(dt_s)
            return None, n_done, n_done * h, self._failure(n_done, h)
        alpha, c1, c2, c3 = (float(v) for v in self.signals)
        return (Measurement(self.t_s + dt_s, alpha, c1, c2, c3, self._link_points()), n_done,
                dt_s, "")

    def advance_signals(self, torque_nm: float, dt_s: float) -> np.ndarray:
        """:meth:`advance` without building a :class:`Measurement`: the fast path of an observer.

        Returns a read-only view of ``[alpha (rad), C1, C2, C3 (1/m)]`` at the end of the
        interval, overwritten by the next tick.  Same checks, status and counters as
        :meth:`advance`.

        Raises
        ------
        PlantStateError, ArgumentError, SolverError
            As :meth:`advance`.
        """
        self._check_step(torque_nm, dt_s)
        ok, n_done = self._integrate(torque_nm, dt_s)
        if not ok:
            self.fail(n_done, dt_s)
            raise SolverError(self.message)
        self._record(n_done, dt_s)
        return self.signals

    @property
    def signals(self) -> np.ndarray:
        """Read-only view of ``[alpha (rad), C1, C2, C3 (1/m)]`` after the last tick."""
        view = self._out[self._signal_slots]
        view.flags.writeable = False
        return view

    def fail(self, n_done: int, dt_s: float) -> str:
        """Record a tick of ``dt_s`` that failed after ``n_done`` steps (here or in a compiled
        loop); returns the message (the plant is then ``failed``, as after :meth:`advance`)."""
        self._check_running()
        h = self.step_size(dt_s)
        message = self._failure(n_done, h)
        self._record(n_done, n_done * h, failure=message)
        return message

    def step_size(self, dt_s: float) -> float:
        raise NotImplementedError

    def _integrate(self, torque_nm: float, dt_s: float) -> tuple[bool, int]:
        raise NotImplementedError

    def _failure(self, n_done: int, h: float) -> str:
        raise NotImplementedError

    def _link_points(self) -> tuple:
        raise NotImplementedError
