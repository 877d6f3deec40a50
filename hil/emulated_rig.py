"""The emulated rig: the prototype played by an Exudyn plant, stepped once per tick.

:class:`EmulatedRig` is what the emulator process steps every T = 2 ms.  Each tick it plays the
drive and the rig's cards:

1. faults due by the tick's start time act (:mod:`hil.faults`);
2. the drive takes this tick's command, if one arrived (its requests first, then its DAC code),
   or keeps the last one; with no valid command for the watchdog timeout it trips;
3. the torque it delivers over the tick is ``dac_to_torque(code) * gain``, plus the motor's
   friction (the profile's numbers in the one friction law,
   :func:`model_builder.friction.friction_torque_nm`, which the twin's plant runs too) at the
   crank rate of the start of each of the fewest equal parts of the tick whose held sample
   removes at most half the hub's speed (:func:`model_builder.friction.sampling_divisions`,
   as the twin's plant divides its intervals: one part for the default profile);
   when the drive is not enabled it delivers no torque and the holding brake (the brake at A of
   section 3 of [Trevisani 2003]) holds the crank where it is;
4. the plant advances one tick; the drive's low-pass and encoder, the strain-gauge amplifiers
   (plus the profile's bias and seeded noise) and the ADCs read the new state
   (:class:`hil.sensors.SimulatedSensors`, :mod:`hil.signals`).

The drive's state follows CiA 402 in miniature (``docs/protocol.md``): ``enable`` and ``stop``
are requests, not levels; a trip is cleared only by an explicit ``clear_trip``, after which the
drive stays disabled until an ``enable``.

In observe mode the rig runs the paper's controller itself on its own frames
(:class:`OnboardController`); the host's commands then only enable, stop and clear.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, replace

import exudyn as exu
import numpy as np

from controller.config import ControllerConfig
from controller.scheme import PaperController
from model_builder.errors import ArgumentError, PlantStateError, SpecError, TwinError
from model_builder.exudyn_model import ExudynPlant
from model_builder.friction import friction_torque_nm, sampling_divisions
from model_builder.plant import Measurement
from model_builder.spec import LinkageSpec

from hil.faults import (NO_FAULTS, EncoderGlitchFault, FaultPlan, GaugeBiasFault,
                        PhysicalFault, StiffnessFault, TipMassFault, TorqueGainFault,
                        check_tip_mass)
from hil.rig_profile import RigProfile, motor_friction, rig_spec
from hil.sensors import SimulatedSensors
from hil.signals import (DecodedSensors, SensorFrame, SignalConfig, dac_to_torque,
                         decode_sensors, encoder_count, encoder_sectors, rad_to_sectors,
                         torque_to_dac)

# Tolerance on tick start times against round-off in k * T (s).
_TIME_EPS_S = 1e-9
_LINKS = ("crank", "coupler", "follower")


@dataclass(frozen=True, eq=False)
class RigSample:
    """What the rig's cards read at the end of one tick, and what its drive did in that tick.

    Attributes
    ----------
    k : int
        Ticks since the reset (0: the reset's own sample).
    t_s : float
        Rig time of the reading, k T (s).
    frame : SensorFrame
        Encoder counter and ADC codes.
    dac_code : int
        The DAC code the drive applied over the tick that ended at ``t_s`` (0 when disabled).
    command_seq : int or None
        Sequence number of the host command that code came from (None when the drive was
        disabled, in observe mode, or the command had none).
    drive_enabled, watchdog_tripped, command_applied, observe_mode, fault_injected : bool
        Status bits, with the meanings of ``docs/protocol.md``.
    reference_sectors : float
        The onboard controller's reference in observe mode (encoder sectors), else 0.
    truth : Measurement
        The plant's true signals at ``t_s`` (not on the wire: for logs and tests).
    crank_rate_rad_per_s : float
        True angular rate of hub A at ``t_s`` (rad/s).
    motor_torque_nm, friction_torque_nm : float
        Torque the motor delivered and the friction torque on the shaft over the tick (N m;
        the mean of its held samples).
    """

    k: int
    t_s: float
    frame: SensorFrame
    dac_code: int
    command_seq: int | None
    drive_enabled: bool
    watchdog_tripped: bool
    command_applied: bool
    observe_mode: bool
    fault_injected: bool
    reference_sectors: float
    truth: Measurement
    crank_rate_rad_per_s: float
    motor_torque_nm: float
    friction_torque_nm: float


# --- the paper's controller: the only use of its API in this module ----------------------------

def paper_controller(spec: LinkageSpec, config: ControllerConfig) -> PaperController:
    """The controller of section 4.3 for the nominal linkage ``spec``."""
    return PaperController(config, spec)


def controller_torque_nm(controller: PaperController, reference_sectors: float,
                         sensed: DecodedSensors, restart: bool) -> float:
    """One sample of ``controller`` on a decoded frame -> limited torque (N m).

    With ``restart`` the controller is first put at rest on this frame (as the loop's reset).
    """
    if restart:
        controller.reset(reference_sectors, sensed.sectors, sensed.c1_per_m, sensed.c3_per_m)
    return controller.step(reference_sectors, sensed.sectors, sensed.alpha_rad,
                           sensed.c1_per_m, sensed.c3_per_m).total_nm


class OnboardController:
    """The paper's controller run by the rig on its own frames (observe mode).

    It decodes each frame as the host would (:func:`hil.signals.decode_sensors`), computes the
    torque for the crank-angle reference ``reference_rad(t_s)`` and writes its DAC code.  It
    restarts (at rest on the current frame) whenever the drive is enabled.

    Parameters
    ----------
    spec : LinkageSpec
        The nominal linkage (the gravity compensator's model).
    config : ControllerConfig
    signals : SignalConfig
    reference_rad : callable
        Crank-angle reference (rad) as a function of rig time (s).
    """

    def __init__(self, spec: LinkageSpec, config: ControllerConfig, signals: SignalConfig,
                 reference_rad: Callable[[float], float]) -> None:
        self.controller = paper_controller(spec, config)
        self.sampling_time_s = config.sampling_time_s
        self.signals = signals
        self.reference_rad = reference_rad
        self._sectors = 0
        self._restart = True

    def reference_sectors(self, t_s: float) -> float:
        """The reference at rig time ``t_s`` in encoder sectors."""
        return rad_to_sectors(self.reference_rad(t_s), self.signals)

    def restart(self, frame: SensorFrame) -> None:
        """Take the counter's sectors from ``frame``; the next command restarts the controller."""
        self._sectors = decode_sensors(frame, 0, self.signals).sectors
        self._restart = True

    def command(self, t_s: float, frame: SensorFrame) -> int:
        """The DAC code for the frame read at ``t_s``."""
        sensed = decode_sensors(frame, self._sectors, self.signals)
        self._sectors = sensed.sectors
        torque = controller_torque_nm(self.controller, self.reference_sectors(t_s), sensed,
                                      self._restart)
        self._restart = False
        return torque_to_dac(torque, self.signals)


class EmulatedRig:
    """The prototype played by an Exudyn plant: drive, brake, friction, sensors, faults.

    Parameters
    ----------
    spec : LinkageSpec
        The nominal linkage; the plant is built from ``rig_spec(spec, profile)``.
    profile : RigProfile
        The rig's differences from ``spec``, its mesh, step and tick.
    signals : SignalConfig
        The signal chain of the rig's cards.
    faults : FaultPlan
        Faults to inject (only the physical ones act here).
    seed : int, optional
        Seed of the gauge noise; default the profile's.
    onboard : OnboardController, optional
        Run this controller on the rig (observe mode).

    Attributes
    ----------
    status : str
        ``"unset"`` before :meth:`reset`, ``"running"``, or ``"failed"`` (``message`` says why).
    k : int
        Ticks since the reset.
    friction : MotorFriction
        The shaft friction the drive adds (the profile's numbers).
    friction_parts : int
        Held samples of the friction law per tick
        (:func:`model_builder.friction.sampling_divisions` on the rig's hub inertia).
    """

    def __init__(self, spec: LinkageSpec, profile: RigProfile, signals: SignalConfig, *,
                 faults: FaultPlan = NO_FAULTS, seed: int | None = None,
                 onboard: OnboardController | None = None) -> None:
        self.spec = spec
        self.profile = profile
        self.signals = signals
        self.faults = faults
        self.seed = profile.seed if seed is None else int(seed)
        self.onboard = onboard
        self.rig_spec = rig_spec(spec, profile)
        self.friction = motor_friction(profile)
        self.friction_parts = sampling_divisions(self.friction, self.rig_spec.inertia_a_kgm2,
                                           profile.tick_s)
        check_tip_mass(faults, self.rig_spec.mass_c_kg)
        if onboard is not None and abs(onboard.sampling_time_s - profile.tick_s) > _TIME_EPS_S:
            raise SpecError("plant.tick_s", f"expected the onboard controller's sampling time "
                            f"({onboard.sampling_time_s:g} s), got {profile.tick_s:g}",
                            profile.source)
        self.plant = ExudynPlant(self.rig_spec, profile.mesh, max_step_s=profile.max_step_s,
                                 rho_inf=profile.rho_inf,
                                 newton_tolerance=profile.newton_tolerance)
        self.sensors = SimulatedSensors(signals, profile.tick_s)
        self.status = "unset"
        self.message = ""
        self._clear()

    @property
    def tick_s(self) -> float:
        return self.profile.tick_s

    def _clear(self) -> None:
        """The state of a fresh run: drive disabled, faults pending, noise from the seed."""
        self.k = 0
        self._rng = np.random.default_rng(self.seed)
        self._pending = list(self.faults.physical)
        self._fault_injected = False
        self._gain = self.profile.torque_gain
        self._mass_c_kg = self.rig_spec.mass_c_kg
        self._bias = dict(zip((1, 3), self.profile.gauge_bias_per_m))
        self._glitch_sectors = 0
        self._enabled = self._tripped = False
        self._silent_ticks = 0
        self._code, self._seq = 0, None
        self._rate = 0.0
        self._frame: SensorFrame | None = None

    def reset(self, alpha0_rad: float) -> RigSample:
        """Static equilibrium at crank angle ``alpha0_rad``, drive disabled, brake on, t = 0.

        Every fault is re-armed and the gauge noise restarts from the seed.

        Raises
        ------
        TwinError
            If the plant's equilibrium fails (the rig is then ``failed``).
        """
        self.status, self.message = "unset", ""
        try:
            m = self.plant.reset(alpha0_rad)
        except TwinError as exc:
            self.status, self.message = "failed", f"reset failed: {exc}"
            raise
        self._clear()
        self._brake(True)
        self._frame = self._read(m, first=True)
        self.status = "running"
        observe = self.onboard is not None
        reference = self.onboard.reference_sectors(0.0) if observe else 0.0
        return RigSample(0, 0.0, self._frame, 0, None, False, False, False, observe, False,
                         reference, m, 0.0, 0.0, 0.0)

    def warm_up(self, alpha0_rad: float) -> None:
        """Reset and play two ticks, to be reset again before the run: the plant's first ticks
        after its first reset pay the solver's first-call costs (22-25 ms measured, against
        0.6-1 ms), which a rig's first frames must not: the host would take them for a
        silence.

        Raises
        ------
        TwinError
            If the plant's equilibrium or its ticks fail.
        """
        self.reset(alpha0_rad)
        self.tick()
        self.tick()

    def tick(self, dac_code: int | None = None, command_seq: int | None = None,
             enable: bool = False, *, stop: bool = False, clear_trip: bool = False
             ) -> RigSample:
        """One tick: take the command (``dac_code`` None: none arrived), act, read.

        Parameters
        ----------
        dac_code : int or None
            The DAC code of the valid command that arrived for this tick, or None.
        command_seq : int or None
            Its sequence number.
        enable, stop, clear_trip : bool
            Its drive requests (``docs/protocol.md``): clear the trip first, then stop or
            enable (enable is ignored while tripped).  In observe mode the code is ignored, the
            requests still act and the watchdog does not run (the host commands no torque).

        Raises
        ------
        PlantStateError
            If the rig was not reset or has failed.
        ArgumentError
            If ``dac_code`` is out of the DAC's range, or requests come without a command.
        TwinError
            Whatever the plant raised (the rig is then ``failed``).
        """
        if self.status != "running":
            raise PlantStateError(f"emulated rig is {self.status}: "
                                  f"{self.message or 'reset it first'}")
        self._check_command(dac_code, enable, stop, clear_trip)
        t_s = self.k * self.tick_s
        while self._pending and self._pending[0].at_s <= t_s + _TIME_EPS_S:
            self._inject(self._pending.pop(0))
        self._drive_requests(dac_code, command_seq, enable, stop, clear_trip)
        reference, code = 0.0, 0
        if self.onboard is not None:
            reference = self.onboard.reference_sectors(t_s)
            if self._enabled:
                code = self.onboard.command(t_s, self._frame)
        elif self._enabled:
            code = self._code
        motor = dac_to_torque(code, self.signals) * self._gain
        friction = 0.0
        part_s = self.tick_s / self.friction_parts
        lk = self.plant.linkage
        try:
            for _ in range(self.friction_parts):
                held = friction_torque_nm(self._rate, self.friction)
                m = self.plant.advance(motor + held, part_s)
                friction += held / self.friction_parts
                self._rate = float(lk.mbs.GetNodeOutput(
                    lk.hub_a, exu.OutputVariableType.Coordinates_t)[2])
        except TwinError as exc:
            self.status = "failed"
            self.message = f"tick {self.k} (t = {t_s:.4f} s): {exc}"
            raise
        self._frame = self._read(m, first=False)
        self.k += 1
        applied = self._enabled and self.onboard is None
        return RigSample(self.k, self.k * self.tick_s, self._frame, code,
                         self._seq if applied else None, self._enabled, self._tripped, applied,
                         self.onboard is not None, self._fault_injected, reference, m,
                         self._rate, motor, friction)

    def _check_command(self, dac_code: int | None, enable: bool, stop: bool,
                       clear_trip: bool) -> None:
        if dac_code is None:
            if enable or stop or clear_trip:
                raise ArgumentError("dac_code", "expected a command (a DAC code) with the "
                                    "drive requests, got None")
            return
        half = 2 ** (self.signals.dac_bits - 1)
        if isinstance(dac_code, bool) or not isinstance(dac_code, (int, np.integer)) \
                or not -half <= dac_code < half:
            raise ArgumentError("dac_code", f"expected an integer in [{-half}, {half - 1}], "
                                f"got {dac_code!r}")

    def _drive_requests(self, dac_code: int | None, command_seq: int | None, enable: bool,
                        stop: bool, clear_trip: bool) -> None:
        """The drive's state machine for this tick's command (or its absence)."""
        was_enabled = self._enabled
        if dac_code is not None:
            self._silent_ticks = 0
            self._code, self._seq = int(dac_code), command_seq
            if clear_trip:
                self._tripped = False
            if stop:
                self._enabled = False
            elif enable and not self._tripped:
                self._enabled = True
        elif self._enabled and self.onboard is None:
            self._silent_ticks += 1
            if self._silent_ticks * self.tick_s >= self.profile.watchdog_timeout_s - _TIME_EPS_S:
                self._enabled, self._tripped = False, True
        if self._enabled != was_enabled:
            self._brake(not self._enabled)
            if self._enabled and self.onboard is not None:
                self.onboard.restart(self._frame)

    def _brake(self, engaged: bool) -> None:
        """Engage the holding brake where the crank is now, or release it."""
        self.plant.set_crank_lock(engaged)

    def _inject(self, fault: PhysicalFault) -> None:
        """Apply one physical fault to the rig as it is now."""
        lk = self.plant.linkage
        if isinstance(fault, StiffnessFault):
            for elem in lk.link_elements[_LINKS.index(fault.link)]:
                ej = lk.mbs.GetObjectParameter(elem, "bendingStiffness")
                lk.mbs.SetObjectParameter(elem, "bendingStiffness", ej * fault.factor)
        elif isinstance(fault, TipMassFault):
            self._mass_c_kg += fault.delta_kg
            self.plant.set_bearing_mass("C", self._mass_c_kg)
        elif isinstance(fault, TorqueGainFault):
            self._gain *= fault.factor
        elif isinstance(fault, GaugeBiasFault):
            self._bias[fault.channel] += fault.bias_per_m
        elif isinstance(fault, EncoderGlitchFault):
            self._glitch_sectors += fault.sectors
        self._fault_injected = True

    def _read(self, m: Measurement, first: bool) -> SensorFrame:
        """The cards' reading of ``m``: gauges with bias and noise, drive filter, encoder."""
        noise = self._rng.standard_normal(2) * self.profile.gauge_noise_per_m
        gauged = replace(m, c1_per_m=m.c1_per_m + self._bias[1] + noise[0],
                         c3_per_m=m.c3_per_m + self._bias[3] + noise[1])
        frame = self.sensors.reset(gauged) if first else self.sensors.read(gauged)
        if self._glitch_sectors:
            sectors = encoder_sectors(self.sensors.drive_alpha_rad, self.signals)
            frame = replace(frame, encoder_count=encoder_count(sectors + self._glitch_sectors,
                                                               self.signals))
        return frame


@dataclass(frozen=True)
class TickCost:
    """Wall time of the rig's ticks (ms): median, 99th percentile and worst of ``n_ticks``."""

    n_ticks: int
    p50_ms: float
    p99_ms: float
    max_ms: float


def time_ticks(rig: EmulatedRig, n_ticks: int, alpha0_rad: float = 0.0) -> TickCost:
    """Time ``n_ticks`` ticks of an observe-mode rig from a reset at ``alpha0_rad``.

    The onboard controller drives the rig (so the load is a controlled motion, e.g. the paper's
    step); only :meth:`EmulatedRig.tick` is timed, which includes that controller's step.

    Raises
    ------
    ArgumentError
        If the rig has no onboard controller or ``n_ticks`` < 1.
    """
    if rig.onboard is None:
        raise ArgumentError("rig", "expected a rig in observe mode (with an onboard controller)")
    if n_ticks < 1:
        raise ArgumentError("n_ticks", f"expected at least 1 tick, got {n_ticks!r}")
    rig.reset(alpha0_rad)
    wall = np.empty(n_ticks)
    for k in range(n_ticks):
        start = time.perf_counter()
        if k == 0:
            rig.tick(0, 0, True)
        else:
            rig.tick()
        wall[k] = time.perf_counter() - start
    wall *= 1e3
    return TickCost(n_ticks, float(np.percentile(wall, 50)), float(np.percentile(wall, 99)),
                    float(wall.max()))
