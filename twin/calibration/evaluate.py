"""The fit's model evaluation: a candidate spec's twin driven over every segment, its residuals.

For coordinates x of the fitted parameters (:mod:`twin.calibration.parameters`) the spec's
parsed TOML gets the values at their paths and is read by the one spec reader
(:func:`model_builder.spec.spec_from_dict`, so every value is checked as in a spec file); the
ERLS twin of that spec -- the lockstep twin's plant: its mesh and step, ``[monitor.observer]``
-- starts each segment at static equilibrium at the rig's measured angle and is driven open loop
by the torque the rig delivered, its motor friction included
(:meth:`model_builder.erls.ErlsPlant.advance_signals`).  Its crank angle goes through the
drive's low-pass (:func:`hil.signals.lowpass_step`), as the rig's encoder reads it.

The residual vector is measured minus twin, frame by frame, in units of each channel's frame
noise (:attr:`~twin.calibration.logs.CalibrationData.noise`): alpha (encoder sectors), C1, C3
(1/m), segment after segment, channel after channel; lost frames are left out.  A twin that
fails inside a segment (a singular pose, a diverged solver) keeps its last signals to the end
of the segment: a large, finite residual.

**The start of a segment is two unknowns of its own.**  A rig "at rest" under closed loop is at
rest only to its encoder: inside one sector the controller sees no error, so the crank creeps
under the small imbalance of its holding torque (measured on an ERLS rig before the paper's
step: -0.3 sector, -6 sectors/s), and its angle is known to +-0.5 sector.  Open loop the saddle
(rigid rate ~1.5 1/s, larger at 45 deg) turns that into several sectors over a 0.5 s segment,
twenty times the encoder's noise, which no physical parameter should absorb.  Each segment
therefore has two nuisance parameters, the start's angle within its sector and its rigid rate,
eliminated by variable projection: their effect on the weighted residuals is linear at these
sizes (a fraction of a sector, a few sectors/s), so the sensitivities ``S_b`` (central
differences at the base spec, :func:`start_sensitivities`) are computed once, and every
residual vector is projected onto the complement of their span, segment by segment
(:func:`project_starts`): the cost is the minimum over the starts.  The sensitivities change
with the parameters only to second order (a few percent of a sector-sized correction).

:func:`evaluate_batch` is the Dask task (a pure function of its arguments: the worker needs only
the installed package).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from hil.signals import lowpass_coefficients, lowpass_step
from model_builder.erls import ErlsPlant
from model_builder.erls_modal import ModalErlsPlant
from model_builder.errors import TwinError
from model_builder.spec import LinkageSpec, spec_from_dict
from twin.calibration.logs import CalibrationData, Segment
from twin.calibration.parameters import FitParameter, values_of
from twin.studies.document import with_numbers

CHANNELS = ("alpha", "c1", "c3")
CHANNEL_UNITS = ("sectors", "1/m", "1/m")


@dataclass(frozen=True, eq=False)
class FitProblem:
    """Everything an evaluation needs (picklable: shipped to Dask workers once).

    Attributes
    ----------
    document : dict
        The base spec's parsed TOML (with the fitted paths present).
    source : str
        The base spec's file (for messages).
    parameters : tuple of FitParameter
    data : CalibrationData
    mesh : tuple of int
        The twin's elements per link.
    max_step_s : float
        The ERLS twin's integration step (s).
    start_basis : tuple of ndarray
        Per segment, the weighted residual's sensitivity to its start, shape (n_b, 2): per
        sector of angle and per sector/s of rigid rate (:func:`start_sensitivities`); empty:
        the starts are taken as measured, at rest.
    model : str
        The twin's engine (:data:`~twin.loop.configuration.OBSERVER_MODELS`).
    """

    document: dict
    source: str
    parameters: tuple[FitParameter, ...]
    data: CalibrationData
    mesh: tuple[int, int, int]
    max_step_s: float
    start_basis: tuple[np.ndarray, ...] = ()
    model: str = "erls"

    def values(self, x: np.ndarray) -> dict[str, float]:
        return values_of(self.parameters, x)

    def spec_at(self, x: np.ndarray) -> LinkageSpec:
        """The checked spec with the numbers of ``x``."""
        return spec_with(self.document, self.values(x), self.source)


def spec_with(document: Mapping[str, Any], values: Mapping[str, float], source: str
              ) -> LinkageSpec:
    """The spec ``document`` with the numbers at the given paths, read by the spec reader."""
    return spec_from_dict(with_numbers(document, values), source)


def twin_plant(spec: LinkageSpec, mesh: tuple[int, int, int], max_step_s: float,
               model: str = "erls") -> ErlsPlant | ModalErlsPlant:
    """The twin of ``spec`` the fit runs: the ERLS at ``max_step_s``, or the modal ERLS twin
    (its own step) reduced from it."""
    if model == "erls-modal":
        return ModalErlsPlant(spec, mesh, n_modes=spec.erls_modal_modes, link_points=False)
    return ErlsPlant(spec, mesh, max_step_s=max_step_s, link_points=False)


def twin_signals(spec: LinkageSpec, data: CalibrationData, mesh: tuple[int, int, int],
                 max_step_s: float, starts: np.ndarray | None = None, model: str = "erls"
                 ) -> list[np.ndarray]:
    """Per segment, the twin's frames: alpha through the drive's low-pass (sectors), C1, C3
    (1/m) at the end of each tick, shape (n, 3).

    ``starts``, shape (n_segments, 2): each start's change from the measured one, angle
    (sectors) and rigid rate (sectors/s); default none (static equilibrium at the measured
    angle).  ``model``: the twin's engine (:func:`twin_plant`).
    """
    T = data.sampling_time_s
    cfg = data.signals
    lowpass = lowpass_coefficients(cfg.lowpass_rad_per_s, T, cfg.lowpass_discretisation)
    to_sectors = cfg.encoder_sectors_per_rev / (2.0 * math.pi)
    plant = twin_plant(spec, mesh, max_step_s, model)
    if starts is None:
        starts = np.zeros((len(data.segments), 2))
    return [_segment_signals(plant, segment, lowpass, T, to_sectors, start / to_sectors)
            for segment, start in zip(data.segments, starts)]


def _segment_signals(plant: ErlsPlant | ModalErlsPlant, segment: Segment, lowpass, T: float,
                     to_sectors: float, start: np.ndarray) -> np.ndarray:
    """One segment's frames from static equilibrium at the measured angle plus ``start[0]``
    (rad), with the rigid rate ``start[1]`` (rad/s) added."""
    rows = np.empty((segment.n_ticks, 3))
    alpha0 = segment.alpha0_rad + float(start[0])
    try:
        m = plant.reset(alpha0)
        if start[1] != 0.0:
            x, v = plant.state
            v[-1] += float(start[1])          # x = [u_in, q] or [eta, q]: a rigid rate
            plant.set_state(x, v)
    except TwinError:
        rows[:] = (alpha0 * to_sectors, 0.0, 0.0)
        return rows
    filtered = previous = m.alpha_rad
    last = (filtered * to_sectors, m.c1_per_m, m.c3_per_m)
    for j, torque in enumerate(segment.torque_nm):
        try:
            alpha, c1, _, c3 = plant.advance_signals(float(torque), T)
        except TwinError:
            rows[j:] = last
            break
        filtered = lowpass_step(lowpass, filtered, previous, float(alpha))
        previous = float(alpha)
        last = (filtered * to_sectors, float(c1), float(c3))
        rows[j] = last
    return rows


def _weighted(data: CalibrationData, segment: Segment, values: np.ndarray) -> np.ndarray:
    """``values`` (n, 3) of one segment in frame-noise units, channel after channel, at the
    frames the rig observed."""
    scaled = values / data.noise
    return np.concatenate([scaled[np.isfinite(segment.measured[:, j]), j] for j in range(3)])


def raw_residuals(data: CalibrationData, signals: Sequence[np.ndarray]) -> list[np.ndarray]:
    """Per segment, measured minus twin in frame-noise units (not projected)."""
    return [_weighted(data, segment, segment.measured - twin)
            for segment, twin in zip(data.segments, signals)]


def nuisance_matrix(basis: Sequence[np.ndarray]) -> np.ndarray:
    """The weighted residual's change per segment start unknown, shape (n, 2 B): each
    segment's two columns of ``basis`` on its rows, zero on the other segments'."""
    blocks = []
    for b, S in enumerate(basis):
        block = np.zeros((S.shape[0], 2 * len(basis)))
        block[:, 2 * b:2 * b + 2] = S
        blocks.append(block)
    return np.concatenate(blocks) if blocks else np.zeros((0, 0))


def eliminate(data: CalibrationData, basis: Sequence[np.ndarray],
              signals: Sequence[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """The weighted residuals with each segment's best start change taken out (variable
    projection), and those changes (sectors, sectors/s), shape (n_segments, 2); without a
    basis the residuals as they are and zero changes."""
    r = np.concatenate(raw_residuals(data, signals))
    if not basis:
        return r, np.zeros((len(data.segments), 2))
    A = nuisance_matrix(basis)
    coefficients = np.linalg.lstsq(A, r, rcond=None)[0]
    return r - A @ coefficients, coefficients.reshape(-1, 2)


def residuals(data: CalibrationData, signals: Sequence[np.ndarray],
              basis: Sequence[np.ndarray] = ()) -> np.ndarray:
    """Measured minus twin in frame-noise units, every observed frame, each segment's start
    projected out when ``basis`` is given (see the module)."""
    return eliminate(data, basis, signals)[0]


def n_nuisance(problem: FitProblem) -> int:
    """How many unknowns :func:`residual_vector` eliminates."""
    return 2 * len(problem.start_basis)


START_STEPS = (0.25, 5.0)
"""Central-difference steps of a start: angle (sectors), rigid rate (sectors/s)."""


def start_sensitivities(spec: LinkageSpec, data: CalibrationData, mesh: tuple[int, int, int],
                        max_step_s: float, model: str = "erls") -> tuple[np.ndarray, ...]:
    """Per segment, d(twin)/d(start) in frame-noise units per sector and per sector/s, shape
    (n_b, 2), by central differences of :data:`START_STEPS` (four twin runs)."""
    n = len(data.segments)
    columns = []
    for j, step in enumerate(START_STEPS):
        offset = np.zeros((n, 2))
        offset[:, j] = step
        plus = twin_signals(spec, data, mesh, max_step_s, offset, model)
        minus = twin_signals(spec, data, mesh, max_step_s, -offset, model)
        columns.append([_weighted(data, segment, (p - m) / (2.0 * step))
                        for segment, p, m in zip(data.segments, plus, minus)])
    return tuple(np.column_stack(pair) for pair in zip(*columns))


def truncated(problem: FitProblem, horizon_s: float) -> FitProblem:
    """``problem`` on the first ``horizon_s`` of every segment (its start basis cut alike)."""
    n = max(1, round(horizon_s / problem.data.sampling_time_s))
    segments = tuple(replace(s, torque_nm=s.torque_nm[:n], measured=s.measured[:n])
                     for s in problem.data.segments)
    basis = tuple(S[np.concatenate([np.flatnonzero(np.isfinite(s.measured[:, j])) < n
                                    for j in range(3)])]
                  for S, s in zip(problem.start_basis, problem.data.segments))
    return replace(problem, data=replace(problem.data, segments=segments), start_basis=basis)


def with_start_basis(problem: FitProblem) -> FitProblem:
    """``problem`` with the start sensitivities at its base spec (x = 0)."""
    spec = problem.spec_at(np.zeros(len(problem.parameters)))
    return replace(problem, start_basis=start_sensitivities(spec, problem.data, problem.mesh,
                                                            problem.max_step_s, problem.model))


def row_labels(data: CalibrationData) -> tuple[np.ndarray, np.ndarray]:
    """For each residual row: its segment index and its channel (0 alpha, 1 C1, 2 C3)."""
    segments, channels = [], []
    for segment in data.segments:
        for j in range(3):
            n = int(np.isfinite(segment.measured[:, j]).sum())
            segments.append(np.full(n, segment.index))
            channels.append(np.full(n, j))
    return np.concatenate(segments), np.concatenate(channels)


def residual_vector(problem: FitProblem, x: np.ndarray) -> np.ndarray:
    """The weighted residuals of the twin at coordinates ``x``, starts projected out."""
    spec = problem.spec_at(np.asarray(x, dtype=float))
    return residuals(problem.data, twin_signals(spec, problem.data, problem.mesh,
                                                problem.max_step_s, model=problem.model),
                     problem.start_basis)


def fitted_signals(problem: FitProblem, x: np.ndarray) -> tuple[list[np.ndarray], np.ndarray]:
    """The twin's frames at ``x`` from each segment's best start (what the fit compares with
    the rig), and those starts' changes (sectors, sectors/s), shape (n_segments, 2)."""
    spec = problem.spec_at(np.asarray(x, dtype=float))
    data = problem.data
    plain = twin_signals(spec, data, problem.mesh, problem.max_step_s, model=problem.model)
    if not problem.start_basis:
        return plain, np.zeros((len(data.segments), 2))
    _, starts = eliminate(data, problem.start_basis, plain)
    return (twin_signals(spec, data, problem.mesh, problem.max_step_s, starts, problem.model),
            starts)


def evaluate_batch(problem: FitProblem, xs: Sequence[np.ndarray]) -> list[np.ndarray]:
    """:func:`residual_vector` at each of ``xs`` (one Dask task)."""
    return [residual_vector(problem, x) for x in xs]
