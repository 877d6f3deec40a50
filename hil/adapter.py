"""The rig as a plant: :class:`RigAdapter` (the rig as a :class:`~model_builder.plant.Plant`, its
cards as the loop's :class:`~hil.sensors.Sensors`) over a :class:`~hil.link.RigLink`.

The rig sends one frame per tick from its own clock; the host answers each with one command
(docs/protocol.md: section 7 the timing contract, section 8 this module).  The adapter never
sleeps a fixed T: it waits on the socket until the next valid frame or a deadline, so the rig's
clock paces the loop.  Its reset opens a session (the handshake of section 5: hellos until the
rig's first frame of the session comes); in observe mode a keepalive every
:data:`KEEPALIVE_INTERVAL_S` keeps that session live (section 5.5).  When
the rig falls silent for :data:`HOST_SILENCE_S` the adapter commands zero torque every tick,
records a ``rig-silent`` event and keeps listening; ``advance`` then returns every tick with the
last measurement and :attr:`RigAdapter.frame_is_fresh` false (the caller checks it: no
exception, so the loop keeps running).  One thread uses a link and its adapter.
"""

from __future__ import annotations

import math
import time
from collections import deque
from collections.abc import Callable
from dataclasses import asdict, dataclass
from typing import Literal, NoReturn

import numpy as np

from model_builder.errors import ArgumentError
from model_builder.plant import Measurement, SteppedPlant

from hil.link import (COMMAND_DEADLINE_S, HELLO_INTERVAL_S, TICK_S, LinkCounters, RigError,
                      RigLink)
from hil.protocol import CommandBits, Frame, FrameStatus
from hil.signals import (SensorFrame, SignalConfig, dac_to_torque, decode_sensors, torque_to_dac,
                         warm_host_chain)
HOST_SILENCE_S = 10e-3
"""No valid frame for this long (s): the host commands zero torque and records ``rig-silent``."""
RESET_TIMEOUT_S = 2.0
"""How long :meth:`RigAdapter.reset` waits for the rig's first frame (s)."""
KEEPALIVE_INTERVAL_S = 0.1
"""In observe mode the host keeps its session live with a keepalive this often (s): five per
rig peer timeout (0.5 s), so that a lost one or a stalled tick does not end the session."""
EVENT_KINDS = ("rig-silent", "rig-resumed", "drive-tripped", "drive-disabled")

_NS = 1_000_000_000


class RigTimeoutError(RigError):
    """No valid frame arrived from the rig in time."""


class RigBusyError(RigError):
    """The rig refused to open a session: another host's session is live."""


@dataclass(frozen=True)
class RigEvent:
    """Something the adapter noticed about the rig.

    Attributes
    ----------
    kind : str
        One of :data:`EVENT_KINDS`.
    t_s : float
        Rig time of the newest valid frame (s): its sequence number since the reset's frame,
        times T (for a silence: the frame after which the rig fell silent).
    host_t_s : float
        Host monotonic time since the reset's frame arrived (s), when the event was recorded.
    frame_sequence : int
        Sequence of that frame.
    silence_s : float
        Time without a valid frame (s): so far (``rig-silent``), in all (``rig-resumed``); NaN
        for the drive events.
    message : str
    """

    kind: str
    t_s: float
    host_t_s: float
    frame_sequence: int
    silence_s: float
    message: str

    def as_dict(self) -> dict[str, float | int | str]:
        return asdict(self)


@dataclass(frozen=True)
class HostTiming:
    """How fast the host answered frames (control mode).

    Attributes
    ----------
    n_commands : int
        Commands answering a frame since the reset.
    late_commands : int
        Those sent more than :data:`COMMAND_DEADLINE_S` after their frame arrived.
    commands_not_applied : int
        Frames saying the command answering the previous frame was not applied: it came after
        the rig's deadline, was lost, or the drive was off (the rig's side of lateness).
    n_window : int
        Commands in the ring buffer the percentiles are over.
    compute_p50_us, compute_p99_us, compute_max_us : float
        Host time from a frame's arrival to its command's send (µs); NaN before any.
    """

    n_commands: int
    late_commands: int
    commands_not_applied: int
    n_window: int
    compute_p50_us: float
    compute_p99_us: float
    compute_max_us: float


class RigAdapter(SteppedPlant):
    """The rig as a :class:`~model_builder.plant.Plant`, paced by the rig's frames.

    Parameters
    ----------
    link : RigLink
        The open link (the caller closes it); an in-process fake with the same ``rig``,
        ``receive``, ``send_command``, ``send_hello``, ``send_keepalive``, ``begin_session``,
        ``refusal``, ``arrival_ns``, ``passed_over`` and ``counters`` will do.
    signals : SignalConfig
        The signal chain: DAC codes <-> torque, counter and ADC codes -> alpha, C1, C3.
    mode : {"control", "observe"}
        ``"control"``: the host commands; ``advance(torque_nm, dt_s)`` sends the command for the
        current frame, ``torque_to_dac(torque_nm)``, then waits for the next frame.
        ``"observe"``: the rig runs its own controller; the host sends nothing but the reset's
        handshake and a keepalive every :data:`KEEPALIVE_INTERVAL_S`, ``advance`` ignores the
        torque and waits; the applied torque is the frame's DAC code.
    tick_s, silence_s, reset_timeout_s : float
        The rig's T, the host watchdog's threshold, the reset's wait (s).
    hello_interval_s : float
        How often the reset says hello while the rig's first frame does not come (s).
    on_event : callable, optional
        Called with every :class:`RigEvent` as it is recorded.
    timing_window : int
        Commands kept for the compute-time percentiles (a ring buffer).
    clock_ns : callable
        The host's monotonic clock (ns), the one the link stamps arrivals with.

    Attributes
    ----------
    while_waiting : callable or None
        Called by :meth:`advance` once per fresh frame, after that frame's command is sent and
        before the wait for the next one: work that must not delay the command (the lockstep
        twin's step on the frame) goes there.

    Notes
    -----
    Measurements: alpha from the unwrapped encoder counter, C1 and C3 from the ADC codes, C2 NaN
    (no gauge on the coupler), ``t_s`` the rig time (the frame's sequence number since the
    reset's frame, times T: one time base however the frames' clocks run), no drawing points.
    The loop's :class:`~hil.sensors.Sensors` is :attr:`sensors` (``reset`` means something else
    to a plant and to sensors, so one object cannot be both).

    Reset: the adapter begins a new session on the link and says hello
    (:meth:`~hil.link.RigLink.send_hello`, docs/protocol.md section 5) every
    ``hello_interval_s`` until the session's first frame or ``reset_timeout_s``
    (:class:`RigBusyError` if the rig refused every hello as ``busy``, else
    :class:`RigTimeoutError`).

    Silence: without a valid frame for ``silence_s`` after the last one, ``advance`` returns the
    last measurement with :attr:`frame_is_fresh` false, records ``rig-silent`` and (control
    mode) sends the safe state, DAC code 0 with ``STOP`` (the drive disabled, its brake holding the
    crank); while silent it does so every ``tick_s``.  The first valid frame after that records
    ``rig-resumed`` and is returned fresh; the drive is enabled again as after a reset.  The
    torque the loop asks for while silent is not sent.
    """

    name = "rig"

    def __init__(self, link: RigLink, signals: SignalConfig, *,
                 mode: Literal["control", "observe"] = "control", tick_s: float = TICK_S,
                 silence_s: float = HOST_SILENCE_S, reset_timeout_s: float = RESET_TIMEOUT_S,
                 hello_interval_s: float = HELLO_INTERVAL_S,
                 on_event: Callable[[RigEvent], None] | None = None,
                 timing_window: int = 4096,
                 clock_ns: Callable[[], int] = time.monotonic_ns) -> None:
        super().__init__()
        if mode not in ("control", "observe"):
            raise ArgumentError("mode", f"expected 'control' or 'observe', got {mode!r}")
        for argument, value in (("tick_s", tick_s), ("silence_s", silence_s),
                                ("reset_timeout_s", reset_timeout_s),
                                ("hello_interval_s", hello_interval_s)):
            if not (math.isfinite(value) and value > 0.0):
                raise ArgumentError(argument, f"expected a positive time (s), got {value!r}")
        if timing_window < 1:
            raise ArgumentError("timing_window", f"expected >= 1 commands, got {timing_window}")
        self.link, self.signals, self.mode = link, signals, mode
        self.tick_s, self.silence_s, self.reset_timeout_s = tick_s, silence_s, reset_timeout_s
        self._tick_ns = round(tick_s * _NS)
        self.hello_interval_s = hello_interval_s
        self._keepalive_interval_ns = round(KEEPALIVE_INTERVAL_S * _NS)
        self.on_event = on_event
        self.while_waiting: Callable[[], None] | None = None
        self._clock_ns = clock_ns
        self.sensors = RigSensors(self)
        self._compute_ns: deque[int] = deque(maxlen=timing_window)
        self._clear()
        warm_host_chain(signals)     # compiled now, not at the first frame (hil.signals)

    def _clear(self) -> None:
        self._events: list[RigEvent] = []
        self._compute_ns.clear()
        self._n_commands = self._late = self._not_applied = 0
        self._frame: Frame | None = None
        self._measurement: Measurement | None = None
        self._fresh = self._silent = self._answered = self._tripped = self._enabled = False
        self._enable_pending = self.mode == "control"
        self._answer_sequence = self._stop_sequence = -1
        self._bits = CommandBits(0)
        self._sectors = 0
        self._reset_ns = self._arrival_ns = self._silent_tick_ns = 0
        self._first_sequence = self._before_start = self._keepalive_ns = 0

    @property
    def frame(self) -> Frame | None:
        """The rig frame of the current measurement."""
        return self._frame

    @property
    def before_start(self) -> int:
        """Valid frames the reset read before the newest one it started from (passed over:
        the rig was already streaming when the host began to read)."""
        return self._before_start

    @property
    def first_sequence(self) -> int:
        """The sequence number of the reset's frame, where the host's time starts (a rig that
        numbers its frames from its session's start, as the emulator does, then puts that
        frame at ``first_sequence`` T of its own time)."""
        return self._first_sequence

    @property
    def frame_is_fresh(self) -> bool:
        """Whether the last reset/advance returned a new frame (false while the rig is silent)."""
        return self._fresh

    @property
    def silent(self) -> bool:
        """Whether the host watchdog has found the rig silent (no valid frame for silence_s)."""
        return self._silent

    @property
    def sensor_frame(self) -> SensorFrame:
        """What the rig's cards read for the current frame: raw counter and ADC codes."""
        return self.sensor_frame_of(self._frame)

    @property
    def applied_torque_nm(self) -> float:
        """Torque (N m) the drive applied over the interval that ended at the current frame."""
        return self.applied_torque_of(self._frame)

    @property
    def passed_over(self) -> tuple[Frame, ...]:
        """Valid frames that came before the current one in the same read, oldest first: the
        host was late and the loop answers the newest only (counted as ``superseded``); the
        rig measured them all.  Empty when the current frame is not fresh."""
        return self.link.passed_over if self._fresh else ()

    @staticmethod
    def sensor_frame_of(frame: Frame) -> SensorFrame:
        """What the rig's cards read for ``frame``: raw counter and ADC codes."""
        return SensorFrame(frame.encoder_count, frame.adc_c1, frame.adc_c3)

    def applied_torque_of(self, frame: Frame) -> float:
        """Torque (N m) the drive applied over the interval that ended at ``frame``."""
        return dac_to_torque(frame.dac_code, self.signals)

    def rig_time_s(self, frame: Frame) -> float:
        """``frame``'s rig time (s): its sequence number since the reset's frame, times T
        (exact to the nanosecond: the frame's clock may be anything its checks let through)."""
        return (frame.sequence - self._first_sequence) % 2**32 * self._tick_ns / _NS

    @property
    def arrival_ns(self) -> int:
        """Host monotonic clock (ns) when the current frame was read."""
        return self._arrival_ns

    @property
    def reset_ns(self) -> int:
        """Host monotonic clock (ns) when the reset's frame was read: the host's time 0."""
        return self._reset_ns

    @property
    def silent_for_s(self) -> float:
        """How long the rig has been silent (s since the last valid frame; 0 while it is not)."""
        return (self._clock_ns() - self._arrival_ns) / _NS if self._silent else 0.0

    @property
    def events(self) -> tuple[RigEvent, ...]:
        """Events since the reset, in order."""
        return tuple(self._events)

    @property
    def timing(self) -> HostTiming:
        """Host compute time per tick (frame arrival -> command sent) and lateness counts."""
        us = np.array(self._compute_ns, dtype=float) * 1e-3
        p50, p99, top = (np.percentile(us, [50, 99, 100]) if us.size else [math.nan] * 3)
        return HostTiming(self._n_commands, self._late, self._not_applied, us.size, float(p50),
                          float(p99), float(top))

    def _reset_impl(self, alpha0_rad: float) -> tuple[Measurement, float]:
        """Wait for the rig's newest frame, saying hello while it does not come; alpha0_rad is
        not used: the rig is where it is.

        The holding torque is the torque the drive applied over the interval that ended at that
        frame: 0 while the drive is disabled (a control-mode start, before the first command's
        ENABLE), the rig's own controller's in observe mode.
        """
        self._clear()
        self.link.begin_session()
        before = self.link.counters
        frame = self._first_frame()
        if frame is None:
            self._no_session(before)
        observing = FrameStatus.OBSERVE_MODE in frame.status
        if observing != (self.mode == "observe"):
            raise RigError(f"the rig at {self.link.rig.url} "
                           + ("runs its own controller (OBSERVE_MODE): use observe mode"
                              if observing else "expects commands (no OBSERVE_MODE): use "
                              "control mode"))
        self._reset_ns = self._keepalive_ns = self.link.arrival_ns
        self._first_sequence = frame.sequence
        self._before_start = len(self.link.passed_over)
        self._take(frame)
        return self._measurement, self.applied_torque_nm

    def _no_session(self, before: LinkCounters) -> NoReturn:
        """Why the reset's session did not open: a refusal (busy), or hellos unanswered and
        the datagrams dropped meanwhile."""
        url, counters = self.link.rig.url, self.link.counters
        refusal = self.link.refusal
        if refusal is not None:
            raise RigBusyError(f"rig busy: {url} refused this host's session "
                               f"({refusal.reason.name.lower()}: another host's session is "
                               f"live) for {self.reset_timeout_s:g} s")
        why = []
        if counters.challenges == before.challenges:
            n = counters.hellos - before.hellos
            key = getattr(self.link, "key", None)
            same = f" (fingerprint {key.fingerprint})" if key is not None else ""
            why.append(f"{n} hello{'s' if n != 1 else ''} unanswered: is the rig there, speaking "
                       f"protocol v2, with the same key{same}?")
        if counters.n_dropped > before.n_dropped:
            why.append(f"{counters.n_dropped - before.n_dropped} datagrams dropped, the last as "
                       f"{counters.last_drop.reason}: {counters.last_drop.detail}")
        raise RigTimeoutError(f"no frame from {url} within {self.reset_timeout_s:g} s"
                              + (f" ({'; '.join(why)})" if why else ""))

    def _first_frame(self) -> Frame | None:
        """The first frame of a new session: say hello every hello_interval_s (the link answers
        the challenge as it reads it) until a frame of the session comes or reset_timeout_s has
        passed (None)."""
        deadline_ns = self._clock_ns() + round(self.reset_timeout_s * _NS)
        remaining_s = self.reset_timeout_s
        while True:
            self.link.send_hello()
            frame = self.link.receive(min(self.hello_interval_s, remaining_s))
            remaining_s = (deadline_ns - self._clock_ns()) / _NS
            if frame is not None or remaining_s <= 0.0:
                return frame

    def _advance_impl(self, torque_nm: float, dt_s: float
                      ) -> tuple[Measurement | None, int, float, str]:
        if abs(dt_s - self.tick_s) > 1e-9:
            raise ArgumentError("dt_s", f"expected the rig's tick {self.tick_s:g} s, got {dt_s!r}")
        if self.mode == "control" and self._fresh and not self._answered:
            self._answer(torque_to_dac(torque_nm, self.signals))
        if self.while_waiting is not None and self._fresh:
            self.while_waiting()
        previous = self._measurement.t_s
        now_ns = self._clock_ns()
        if self.mode == "observe" and now_ns - self._keepalive_ns >= self._keepalive_interval_ns:
            self.link.send_keepalive(self._frame.sequence)
            self._keepalive_ns = now_ns
        deadline_ns = (self._silent_tick_ns + round(self.tick_s * _NS) if self._silent
                       else self._arrival_ns + round(self.silence_s * _NS))
        frame = self.link.receive(max(0, deadline_ns - now_ns) / _NS)
        if frame is None:
            self._on_silence()
            return self._measurement, 0, 0.0, ""
        self._take(frame)
        return self._measurement, 1, self._measurement.t_s - previous, ""

    def _answer(self, dac_code: int) -> None:
        """Send the current frame's command; account for its compute time."""
        command = self.link.send_command(self._frame.sequence, dac_code, self._bits)
        self._answered = True
        if command is None:
            return
        # Sent = the command's clock, stamped just before the send: a clock read after it would
        # count the wait for the GIL that the send gives away.
        compute_ns = command.clock_ns - self._arrival_ns
        self._compute_ns.append(compute_ns)
        self._n_commands += 1
        self._late += compute_ns > COMMAND_DEADLINE_S * _NS
        self._answer_sequence = command.sequence

    def _on_silence(self) -> None:
        now_ns = self._clock_ns()
        silence_s = (now_ns - self._arrival_ns) / _NS
        if not self._silent:
            self._silent = True
            action = ("zero torque and STOP (the drive's brake holds the crank) commanded "
                      "every tick" if self.mode == "control" else "listening")
            self._event("rig-silent", silence_s, f"no valid frame from {self.link.rig.url} for "
                        f"{silence_s * 1e3:.1f} ms: {action}")
        self._fresh, self._silent_tick_ns = False, now_ns
        if self.mode == "control":
            stop = self.link.send_command(self._frame.sequence, 0, CommandBits.STOP)
            if stop is not None:
                self._stop_sequence = stop.sequence
            self._enable_pending = True

    def _take(self, frame: Frame) -> None:
        """Make ``frame`` the current one: measurement, events, the bits of its answer."""
        previous, arrival_ns = self._frame, self.link.arrival_ns
        follows = previous is not None and frame.sequence == (previous.sequence + 1) % 2**32
        applied = (FrameStatus.COMMAND_APPLIED in frame.status
                   and frame.command_sequence == self._answer_sequence)
        self._not_applied += self._answered and follows and not applied
        silence_s = (arrival_ns - self._arrival_ns) / _NS
        self._frame, self._arrival_ns = frame, arrival_ns
        if self._silent:
            self._silent = False
            self._event("rig-resumed", silence_s, f"frames from {self.link.rig.url} again after "
                        f"{silence_s * 1e3:.1f} ms")
        self._drive_state(frame)
        decoded = decode_sensors(self.sensor_frame, self._sectors, self.signals)
        self._sectors = decoded.sectors
        self._measurement = Measurement(self.rig_time_s(frame), decoded.alpha_rad,
                                        decoded.c1_per_m, math.nan, decoded.c3_per_m)
        self._fresh, self._answered = True, False

    def _drive_state(self, frame: Frame) -> None:
        """Drive events, and the bits that go with the answer (control mode).

        ENABLE (with CLEAR_TRIP) goes with every answer from the reset, from a watchdog trip
        (commands stopped arriving: the host or the link was away, and is back) or from the
        host's own STOP of a silence, until a frame shows the drive enabled by a command newer
        than that STOP (an older frame may still show it enabled).  A drive disabled without a
        trip (a STOP from elsewhere, the rig's own decision) is reported and left alone.
        """
        status = frame.status
        tripped = FrameStatus.WATCHDOG_TRIPPED in status
        enabled = FrameStatus.DRIVE_ENABLED in status
        control = self.mode == "control"
        since_stop = (self._stop_sequence < 0
                      or 0 < (frame.command_sequence - self._stop_sequence) % 2**32 < 2**31)
        if tripped and not self._tripped:
            self._event("drive-tripped", math.nan, "the rig's drive watchdog tripped: "
                        + ("clearing it and enabling" if control else "observing"))
        elif self._enabled and not (enabled or tripped or self._enable_pending):
            self._event("drive-disabled", math.nan,
                        "the drive was disabled without a trip: not enabled again")
        self._enable_pending = control and (
            tripped or (self._enable_pending and not (enabled and since_stop)))
        self._tripped, self._enabled = tripped, enabled
        self._bits = (CommandBits.CLEAR_TRIP | CommandBits.ENABLE if self._enable_pending
                      else CommandBits(0))

    def _event(self, kind: str, silence_s: float, message: str) -> None:
        event = RigEvent(kind, self.rig_time_s(self._frame),
                         (self._clock_ns() - self._reset_ns) / _NS,
                         self._frame.sequence, silence_s, message)
        self._events.append(event)
        if self.on_event is not None:
            self.on_event(event)


class RigSensors:
    """The rig adapter as the loop's :class:`~hil.sensors.Sensors`: the codes its cards read.

    ``reset`` and ``read`` return the current frame's :class:`~hil.signals.SensorFrame` (the
    measurement argument is the adapter's own); the drive's internal angle is not on the wire.
    """

    def __init__(self, adapter: RigAdapter) -> None:
        self._adapter = adapter

    @property
    def drive_alpha_rad(self) -> float:
        """NaN: the host does not see the drive's filtered angle before quantisation."""
        return math.nan

    def reset(self, measurement: Measurement) -> SensorFrame:
        """The frame of the adapter's reset."""
        return self._adapter.sensor_frame

    def read(self, measurement: Measurement) -> SensorFrame:
        """The frame of the adapter's current measurement (the last one while it is silent)."""
        return self._adapter.sensor_frame
