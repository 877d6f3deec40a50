"""The shared discrete control loop: one tick every T, zero-order hold on the torque.

Each tick k (at t_k = k T):

1. the sensors give the frame of the plant's state at t_k (for a simulated plant: the drive's
   low-pass, the encoder quantisation and wrapping counter, the strain-gauge ADC);
2. the frame is decoded on the controller side (counter unwrapped, codes to 1/m);
3. the controller computes every torque term from the reference and the decoded signals;
4. the limited torque goes through the DAC, and the torque the drive delivers is held on the
   plant (and on every lockstep twin: the same torque) until t_{k+1};
5. the tick's :class:`TickRecord` goes to the optional sink, then to the caller.

The loop knows plants only through the :class:`~model_builder.plant.Plant` protocol, so the same
loop drives a simulation, the rig adapter, or the rig with twins in lockstep.  A tick does no
I/O: a sink that logs should only enqueue the record for a writer thread.  The loop does not pace
itself against the wall clock; a rig adapter blocks in ``advance`` until the next sample.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

from controller.scheme import PaperController, TorqueTerms
from hil.sensors import Sensors, SimulatedSensors
from hil.signals import (DecodedSensors, SensorFrame, SignalConfig, dac_to_torque,
                         decode_sensors, rad_to_sectors, torque_to_dac)
from model_builder.errors import PlantStateError, TwinError
from model_builder.plant import Measurement, Plant


@dataclass(frozen=True, eq=False)
class TickRecord:
    """Everything one tick saw and did.

    Attributes
    ----------
    k : int
        Tick index since the reset.
    t_s : float
        t_k = k T (s).
    reference_rad : float
        Crank-angle reference at t_k.
    plant : Measurement
        The plant's true signals at t_k (before the sensor chain).
    drive_alpha_rad : float
        The drive's low-passed angle before quantisation (NaN when the sensors do not know it).
    frame : SensorFrame
        What the cards read: raw 24-bit counter and ADC codes.
    sensed : DecodedSensors
        The frame decoded: unwrapped sectors, alpha (rad), C1, C3 (1/m).
    terms : TorqueTerms
        Every torque contribution of the controller.
    dac_code : int
        Code written to the DAC.
    torque_nm : float
        Torque the drive delivers for that code, held over [t_k, t_k + T].
    twins : tuple of Measurement
        The lockstep twins' signals at t_k, in the order they were given.
    """

    k: int
    t_s: float
    reference_rad: float
    plant: Measurement
    drive_alpha_rad: float
    frame: SensorFrame
    sensed: DecodedSensors
    terms: TorqueTerms
    dac_code: int
    torque_nm: float
    twins: tuple[Measurement, ...] = field(default=())

    def as_row(self) -> dict[str, float | int]:
        """Flat scalar fields (for CSV or a JSON log message); drawing points left out."""
        row: dict[str, float | int] = {
            "k": self.k, "t_s": self.t_s, "reference_rad": self.reference_rad,
            "alpha_rad": self.plant.alpha_rad, "c1_per_m": self.plant.c1_per_m,
            "c2_per_m": self.plant.c2_per_m, "c3_per_m": self.plant.c3_per_m,
            "drive_alpha_rad": self.drive_alpha_rad,
            "encoder_count": self.frame.encoder_count, "adc_c1": self.frame.adc_c1,
            "adc_c3": self.frame.adc_c3, "sensed_sectors": self.sensed.sectors,
            "sensed_alpha_rad": self.sensed.alpha_rad, "sensed_c1_per_m": self.sensed.c1_per_m,
            "sensed_c3_per_m": self.sensed.c3_per_m,
        }
        row.update(self.terms._asdict())
        row["dac_code"] = self.dac_code
        row["torque_nm"] = self.torque_nm
        for i, m in enumerate(self.twins):
            row.update({f"twin{i}_alpha_rad": m.alpha_rad, f"twin{i}_c1_per_m": m.c1_per_m,
                        f"twin{i}_c2_per_m": m.c2_per_m, f"twin{i}_c3_per_m": m.c3_per_m})
        return row


class ControlLoop:
    """Drive a plant (and lockstep twins) with a controller at a fixed sampling time.

    Parameters
    ----------
    plant : Plant
        The plant the sensors read (a simulation, or the rig adapter).
    controller : PaperController
        Its ``config.sampling_time_s`` is the loop's T.
    signals : SignalConfig
        The signal chain (decoding, DAC; and the simulated sensors when ``sensors`` is None).
    reference : callable
        Crank-angle reference (rad) as a function of t (s).
    sensors : Sensors, optional
        Where frames come from; default :class:`~hil.sensors.SimulatedSensors` on ``plant``.
    twins : sequence of Plant
        Plants advanced with the same delivered torque as ``plant``, tick by tick.
    sink : callable, optional
        Called with each :class:`TickRecord` before the plants advance (so a failing plant does
        not lose the tick); it must not block.
    rig_clock : bool
        Take the loop's time t (of the reference and the records) from the plant's measurement
        instead of k T: for a rig, whose clock does not wait for the host (a frame the host was
        too late for is superseded by the next, and the loop skips that tick, the rig does not).

    Attributes
    ----------
    status : str
        ``"unset"`` before :meth:`reset`, ``"running"``, or ``"failed"`` after a plant raised
        (``message`` says why); a failed loop must be reset.
    k : int
        Ticks done since the reset.
    """

    def __init__(self, plant: Plant, controller: PaperController, signals: SignalConfig,
                 reference: Callable[[float], float], *, sensors: Sensors | None = None,
                 twins: Sequence[Plant] = (), sink: Callable[[TickRecord], None] | None = None,
                 rig_clock: bool = False) -> None:
        self.plant = plant
        self.controller = controller
        self.signals = signals
        self.reference = reference
        self.sampling_time_s = controller.config.sampling_time_s
        self.sensors = sensors if sensors is not None else SimulatedSensors(
            signals, self.sampling_time_s)
        self.twins = tuple(twins)
        self.sink = sink
        self.rig_clock = rig_clock
        self.status = "unset"
        self.message = ""
        self.k = 0
        self._measurement: Measurement | None = None
        self._twin_measurements: tuple[Measurement, ...] = ()
        self._sectors = 0

    def reset(self, alpha0_rad: float) -> None:
        """Put every plant at static equilibrium at ``alpha0_rad`` and the controller at rest."""
        m = self.plant.reset(alpha0_rad)
        self._twin_measurements = tuple(p.reset(alpha0_rad) for p in self.twins)
        frame = self.sensors.reset(m)
        sensed = decode_sensors(frame, 0, self.signals)
        self._sectors = sensed.sectors
        self.controller.reset(rad_to_sectors(self.reference(0.0), self.signals), sensed.sectors,
                              sensed.c1_per_m, sensed.c3_per_m)
        self._measurement = m
        self.k = 0
        self.status, self.message = "running", ""

    @property
    def sectors(self) -> int:
        """The unwrapped encoder sectors of the last decoded frame."""
        return self._sectors

    @property
    def measurement(self) -> Measurement | None:
        """The plant's signals at the current tick (before the sensor chain)."""
        return self._measurement

    def adopt(self, k: int, sectors: int, measurement: Measurement) -> None:
        """Continue from tick ``k`` after a compiled run of the same loop
        (:mod:`twin.loop.compiled`) advanced its plant, sensors and controller in place."""
        self.k, self._sectors, self._measurement = k, sectors, measurement

    def tick(self) -> TickRecord:
        """One sample: sense, decode, control, actuate, hold for T.

        Raises
        ------
        PlantStateError
            If the loop was not reset or has failed.
        TwinError
            Whatever a plant raised while advancing (the loop is then ``failed``).
        """
        if self.status != "running":
            raise PlantStateError(f"control loop is {self.status}: "
                                  f"{self.message or 'reset it first'}")
        m = self._measurement
        t = m.t_s if self.rig_clock else self.k * self.sampling_time_s
        frame = self.sensors.read(m)
        sensed = decode_sensors(frame, self._sectors, self.signals)
        self._sectors = sensed.sectors
        reference = self.reference(t)
        terms = self.controller.step(rad_to_sectors(reference, self.signals), sensed.sectors,
                                     sensed.alpha_rad, sensed.c1_per_m, sensed.c3_per_m)
        code = torque_to_dac(terms.total_nm, self.signals)
        torque = dac_to_torque(code, self.signals)
        record = TickRecord(self.k, t, reference, m, self.sensors.drive_alpha_rad, frame, sensed,
                            terms, code, torque, self._twin_measurements)
        if self.sink is not None:
            self.sink(record)
        try:
            self._measurement = self.plant.advance(torque, self.sampling_time_s)
            self._twin_measurements = tuple(p.advance(torque, self.sampling_time_s)
                                            for p in self.twins)
        except TwinError as exc:
            self.status, self.message = "failed", f"tick {self.k} (t = {t:.4f} s): {exc}"
            raise
        self.k += 1
        return record

    def run(self, n_ticks: int) -> list[TickRecord]:
        """``n_ticks`` ticks; their records in order."""
        return [self.tick() for _ in range(n_ticks)]


def ticks_for(duration_s: float, sampling_time_s: float) -> int:
    """Ticks covering [0, duration] with both ends sampled."""
    return math.floor(duration_s / sampling_time_s + 1e-6) + 1
