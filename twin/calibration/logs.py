"""A rig's logs cut into the stretches the twin is fitted on: each move, from rest, open loop.

The twin is driven by the torque the rig's drive *delivered* (each frame's DAC code), not by
the logged reference through the controller: the delivered torque is the rig's exact input --
with the parts its controller made of the rig's own gauge noise and quantisation -- so at the
true parameters the twin reproduces what the rig did up to the sensors' noise, and the fit's
cost is a smooth function of the parameters (a twin run through its own controller would add
its own encoder, ADC and DAC quantisation: a rough cost).  Open loop the rest pose is a saddle
(rigid rate ~1.5 1/s), so each run is short: a **segment** starts at rest shortly before a
change of the reference (a move), where the rig's state is a static equilibrium at its measured
angle, and lasts a horizon H (0.5 s: the move, its vibrations and their decay; the saddle
grows errors by exp(1.5 H) ~ 2 in it).

A frame at rig time t_s is tick k = round(t_s / T).  A rig's frame reports the torque applied
over the tick that *ended* at it (``twin run``); a simulated loop's log (``twin step``: its
frames are the simulated sensors in ``/plant/measurement``) the torque computed at the frame,
applied over the next tick.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from hil.signals import SignalConfig
from model_builder.errors import ArgumentError
from twin.calibration.parameters import DEFAULT_HORIZON_S
from twin.loop.configuration import Configuration
from twin.logs.reader import read_log
from twin.logs.replay import (FRAME_TOPIC, PLANT_TOPIC, LoggedFrame, logged_configuration,
                              logged_frames, sampling_time_s)

LEAD_S = 0.02              # a segment starts this long before the reference changes
REST_S = 0.05              # ... after the encoder held within REST_SECTORS for this long
REST_SECTORS = 3
TORQUE_JUMP_NM = 0.1       # a move without a logged reference: the torque jumps this much
MIN_SEGMENT_S = 0.1


@dataclass(frozen=True, eq=False)
class Segment:
    """One open-loop stretch of a log.

    Attributes
    ----------
    log : str
        The log's file name.
    index : int
        Its number over all logs.
    t0_s : float
        Rig time of the start frame (s).
    alpha0_rad : float
        The rig's measured angle at the start: the twin starts at static equilibrium there.
    torque_nm : ndarray, shape (n,)
        Torque the drive delivered over tick j (from t0 + j T to t0 + (j + 1) T).
    measured : ndarray, shape (n, 3)
        The rig's frame at the end of tick j: alpha (encoder sectors), C1, C3 (1/m); NaN where
        the frame was lost.
    """

    log: str
    index: int
    t0_s: float
    alpha0_rad: float
    torque_nm: np.ndarray
    measured: np.ndarray

    @property
    def n_ticks(self) -> int:
        return int(self.torque_nm.size)


@dataclass(frozen=True, eq=False)
class CalibrationData:
    """The segments of every log, and what they are compared in.

    Attributes
    ----------
    segments : tuple of Segment
    sampling_time_s : float
        T (s).
    signals : SignalConfig
        The rig's signal chain (drive low-pass, encoder, ADC resolutions).
    noise : ndarray, shape (3,)
        Standard deviation of one frame's alpha (sectors), C1, C3 (1/m): the residuals' units.
    logs : tuple of dict
        Per log: ``path``, ``frames``, ``segments``, ``torque_lag_ticks``, ``spec`` (the spec
        it was run with).
    """

    segments: tuple[Segment, ...]
    sampling_time_s: float
    signals: SignalConfig
    noise: np.ndarray
    logs: tuple[dict, ...]


@dataclass(frozen=True)
class LoadedLog:
    """One log read: its path, frames, configuration (as run), T and torque lag (ticks)."""

    path: str
    frames: tuple[LoggedFrame, ...]
    configuration: Configuration
    sampling_time_s: float
    torque_lag: int


def load_log(path: str | Path, spec: Path | None = None) -> LoadedLog:
    """Read a run's MCAP log: its rig frames and the configuration it ran with.

    ``spec`` replaces the logged spec (for a log that holds none).

    Raises
    ------
    ArgumentError
        The log holds no rig frames (``/rig/measurement``: a ``twin simulate`` log) or no T.
    LogFormatError, SpecError
        As :func:`twin.logs.reader.read_log` and :func:`twin.logs.replay.logged_configuration`.
    """
    log = read_log(path, topics=(FRAME_TOPIC, PLANT_TOPIC))
    frames = tuple(logged_frames(log))
    if len(frames) < 2:
        raise ArgumentError("LOG.mcap", f"{path} holds no rig frames ({FRAME_TOPIC}, or a "
                                        f"simulation's sensors in {PLANT_TOPIC}) to "
                                        f"calibrate on")
    T = sampling_time_s(log)
    if not math.isfinite(T) or T <= 0.0:
        raise ArgumentError("LOG.mcap", f"{path}: no sampling time in the log")
    configuration = logged_configuration(log, spec if "spec" not in log.metadata else None)
    simulated = log.summaries.get(PLANT_TOPIC)
    lag = 0 if simulated is not None and simulated.n_messages > 0 else 1
    return LoadedLog(str(path), frames, configuration, T, lag)


def cut_segments(loaded: LoadedLog, horizon_s: float, first_index: int = 0
                 ) -> list[Segment]:
    """The segments of one log (see the module docstring); none if it has no move from rest."""
    T = loaded.sampling_time_s
    frames = loaded.frames
    k = np.array([round(f.t_s / T) for f in frames])
    k0 = int(k[0])
    n = int(k[-1]) - k0 + 1
    table = np.full((n, 6), np.nan)       # sectors, C1, C3, torque, enabled, reference
    spr = loaded.configuration.signals.encoder_sectors_per_rev
    for ki, f in zip(k - k0, frames):
        table[ki] = (f.sensed.alpha_rad * spr / (2.0 * math.pi), f.sensed.c1_per_m,
                     f.sensed.c3_per_m, f.applied_torque_nm, float(f.drive_enabled),
                     f.reference_rad)
    torque = _held_torque(table[:, 3], loaded.torque_lag)
    enabled = _forward_filled(table[:, 4]) == 1.0     # a lost frame: the drive as before
    starts = _move_starts(table, T)
    n_horizon = max(1, round(horizon_s / T))
    lead, rest = round(LEAD_S / T), round(REST_S / T)
    out: list[Segment] = []
    for i, move in enumerate(starts):
        s = move - lead
        end = min(s + n_horizon, starts[i + 1] - lead if i + 1 < len(starts) else n - 1, n - 1)
        window = table[max(0, s - rest):s + 1, 0]
        if (s - rest < 0 or not np.isfinite(table[s, 0])
                or np.nanmax(window) - np.nanmin(window) > REST_SECTORS):
            continue
        run = enabled[s:end + 1]
        if not run.all():
            end = s + int(np.argmin(run)) - 1
        if (end - s) * T < MIN_SEGMENT_S or not np.isfinite(torque[s:end]).all():
            continue
        out.append(Segment(Path(loaded.path).name, first_index + len(out), (s + k0) * T,
                           table[s, 0] * 2.0 * math.pi / spr, torque[s:end].copy(),
                           table[s + 1:end + 1, :3].copy()))
    return out


def _held_torque(applied: np.ndarray, lag: int) -> np.ndarray:
    """Torque over tick j from the frames' applied torques: frame j + lag's (a lost frame's
    tick takes the next frame's, the code the drive then held)."""
    held = applied[lag:] if lag else applied.copy()
    out = np.full(applied.size, np.nan)
    out[:held.size] = held
    for j in range(held.size - 2, -1, -1):
        if not np.isfinite(out[j]):
            out[j] = out[j + 1]
    return out


def _move_starts(table: np.ndarray, T: float) -> list[int]:
    """Ticks where a move starts: the reference changes (or, without a logged reference, the
    applied torque jumps by :data:`TORQUE_JUMP_NM`)."""
    reference = table[:, 5]
    if np.isfinite(reference).sum() > 1:
        held = _forward_filled(reference)
        jumps = np.flatnonzero(np.abs(np.diff(held)) > 1e-9) + 1
    else:
        torque = _forward_filled(table[:, 3])
        jumps = np.flatnonzero(np.abs(np.diff(torque)) > TORQUE_JUMP_NM) + 1
    starts: list[int] = []
    for j in jumps.tolist():
        if not starts or (j - starts[-1]) * T > MIN_SEGMENT_S:
            starts.append(j)
    return starts


def _forward_filled(x: np.ndarray) -> np.ndarray:
    out = x.copy()
    for j in range(1, out.size):
        if not np.isfinite(out[j]):
            out[j] = out[j - 1]
    return out


def frame_noise(logs: Sequence[LoadedLog]) -> np.ndarray:
    """One frame's noise of alpha (sectors), C1, C3 (1/m), from the logs themselves.

    The encoder's is its quantisation (1/sqrt(12) sector); each gauge's is the robust spread of
    its frame-to-frame differences (median absolute deviation / 0.6745 / sqrt(2): the
    vibrations of the moves are outliers to it), at least its ADC's quantisation.
    """
    signals = logs[0].configuration.signals
    out = np.array([1.0 / math.sqrt(12.0), 0.0, 0.0])
    for j, channel in ((1, 1), (2, 3)):
        values = np.concatenate([np.diff([(f.sensed.c1_per_m, f.sensed.c3_per_m)[j - 1]
                                          for f in log.frames]) for log in logs])
        mad = float(np.median(np.abs(values - np.median(values))))
        lsb = signals.curvature_lsb_per_m(channel)
        out[j] = max(mad / 0.6745 / math.sqrt(2.0), lsb / math.sqrt(12.0))
    return out


def calibration_data(logs: Sequence[LoadedLog], horizon_s: float = DEFAULT_HORIZON_S
                     ) -> CalibrationData:
    """Every log's segments and the frames' noise.

    Raises
    ------
    ArgumentError
        No log holds a move from rest, or the logs' sampling times or signal chains differ.
    """
    T = logs[0].sampling_time_s
    signals = logs[0].configuration.signals
    for log in logs[1:]:
        if (abs(log.sampling_time_s - T) > 1e-9
                or replace(log.configuration.signals, source="") != replace(signals, source="")):
            raise ArgumentError("LOG.mcap", f"{log.path} was run with another sampling time "
                                f"or signal chain than {logs[0].path}")
    segments: list[Segment] = []
    summaries = []
    for log in logs:
        cut = cut_segments(log, horizon_s, len(segments))
        segments += cut
        summaries.append({"path": log.path, "frames": len(log.frames), "segments": len(cut),
                          "torque_lag_ticks": log.torque_lag,
                          "spec": log.configuration.linkage.source})
    if not segments:
        raise ArgumentError("LOG.mcap", "no log holds a move from rest (a change of the "
                                        "reference with the drive enabled) to fit on")
    return CalibrationData(tuple(segments), T, signals, frame_noise(logs), tuple(summaries))
