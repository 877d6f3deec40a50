"""The fit: scipy's trust-region least squares over the parameters the logs determine.

1. The residuals and their forward-difference Jacobian at the base spec (x = 0) are assessed
   (:func:`twin.calibration.identifiability.assess`): parameters the logs do not determine, and
   those the gauges cannot see (:data:`~twin.calibration.model_error.NOT_OBSERVABLE`), are
   fixed at the spec's value and reported, not fitted.
2. **Growing horizons.**  The vibrations after a move last ~40 crank periods in a 0.5 s segment:
   a 3 % error of a link's EJ (1.5 % in frequency) puts the twin's oscillation half a cycle out
   of phase by the segment's end, where the time-domain cost is far from its quadratic basin
   (measured: the base spec's Jacobian column of the crank's EJ is at 0.28 cosine to the one
   at the truth 3 % away, and the first Gauss-Newton step lands nowhere near it).  The fit
   therefore first runs on the first :data:`STAGE_HORIZONS_S` of every segment, each stage
   starting from the last one's estimate: over 60 ms the same error is a tenth of a cycle, the
   cost is near-quadratic, and each stage brings the frequencies close enough for the next.
3. ``scipy.optimize.least_squares`` (``trf``, bounds keeping every value physical) fits the
   determined parameters on the whole segments; each Jacobian is one batch of independent
   twin runs (one per column), evaluated together -- on Dask (:func:`dask_evaluator`) or in
   this process (:func:`serial_evaluator`).
4. A fitted number that moved beyond the physical spread of its kind
   (:data:`~twin.calibration.parameters.PLAUSIBLE_CHANGE`) is absorbing model error: it is put
   back at the spec's value, reported, and the others are fitted again.
5. **Each channel weighted by what the twin leaves in it.**  The residuals start in units of
   each channel's frame noise; at the optimum a channel the twin cannot explain down to its
   noise (C1 on an Exudyn rig: the two engines' crank vibration, ~2 noise units RMS, more
   with Coulomb friction, whose switching at every swing of the hub excites it) is that much
   noisier than its noise says.  Counted at its noise it lends its misfit to whichever
   parameter can reduce it, however little the parameter belongs to it: the viscous friction,
   determined by the crank angle's rigid motion, came out 45-93 % high on drawn rigs, pulled
   up by C1 (measured on a rig at the true numbers, everything else fixed: the crank angle
   alone puts b at +3 % of the truth, C1 alone at +385 %, both at +43 %).  So each channel's
   weight is divided by its RMS at the optimum, where above 1.1 (:func:`channel_scales`:
   feasible generalised least squares, one channel variance each), and the fit continues
   from there; the uncertainties are those of the weighted problem.
6. The Jacobian of every requested parameter at the optimum is assessed again: uncertainties,
   correlations, identifiability after the fit; one run of the twin on a mesh twice as fine
   says how much of the estimate is the twin's own discretisation (in this process).

The structure of the problem is in the residuals: the curvature channels (vibration
frequencies, their decay and the static bending) fix the links' stiffness and the damping, the
crank angle's rigid motion under the delivered torque fixes the friction and the masses; the
Jacobian's singular values say how well the combination is determined.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace

import numpy as np
from scipy.optimize import least_squares

from twin.calibration.evaluate import (FitProblem, evaluate_batch, n_nuisance, residual_vector,
                                       row_labels, truncated)
from twin.calibration.identifiability import Assessment, assess, mesh_shift
from twin.calibration.model_error import NOT_OBSERVABLE
from twin.calibration.parameters import bounds_of, implausible, interior_start
from twin.loop.experiments import Stop, never
from twin.studies.runner import Stopped, results_in_order

Evaluate = Callable[[FitProblem, Sequence[np.ndarray]], list[np.ndarray]]
"""``evaluate(problem, xs)``: the residual vectors of ``problem`` at each of ``xs``."""
MAX_EVALUATIONS = 40
STAGE_HORIZONS_S = (0.06, 0.12, 0.25)
"""Horizons of the preliminary stages (s from each segment's start; the move starts at 20 ms)."""
STAGE_EVALUATIONS = 15
RESCALE_BEYOND = 1.1
"""A channel whose RMS at the optimum exceeds this many of its noise units is weighted by it
(below, the noise estimate's own scatter and the starts' projection are the difference)."""
PHASE_SENSITIVE = "flexural_stiffness_nm2"
"""The stages fit the links' EJ alone (the vibrations' phase); the rest enters smoothly."""


class Interrupted(Exception):
    """Raised inside the optimiser's callbacks when ``stop()`` asks to stop."""


@dataclass(frozen=True, eq=False)
class FitResult:
    """A calibration's outcome (x: the fit's coordinates of every requested parameter).

    Attributes
    ----------
    x : ndarray
        The calibrated coordinates (0 for parameters not fitted).
    fitted : ndarray of bool
    residuals_start, residuals_end : ndarray
        Weighted residuals at the base spec and at the result.
    before, after : Assessment
        At the base spec (decides what is fitted) and at the result.
    status : str
        ``completed`` or ``interrupted`` (the best point so far is kept).
    message : str
        The optimiser's.
    n_evaluations : int
        Twin runs (every segment of every log, once each).
    wall_time_s : float
    channel_scale : ndarray, shape (3,)
        Per channel (alpha, C1, C3), the factor its frame noise was multiplied by for the
        fit's last part and the uncertainties (1: weighted by its noise alone).
    """

    x: np.ndarray
    fitted: np.ndarray
    residuals_start: np.ndarray
    residuals_end: np.ndarray
    before: Assessment
    after: Assessment
    status: str
    message: str
    n_evaluations: int
    wall_time_s: float
    channel_scale: np.ndarray = field(default_factory=lambda: np.ones(3))


def channel_scales(r: np.ndarray, channels: np.ndarray) -> np.ndarray:
    """Per channel (0 alpha, 1 C1, 2 C3), the RMS of the residuals ``r`` (frame-noise units)
    at the optimum where beyond :data:`RESCALE_BEYOND`, else 1: the factor the channel's
    noise is multiplied by."""
    out = np.ones(3)
    for j in range(3):
        pick = channels == j
        rms = float(np.sqrt(np.mean(r[pick] ** 2))) if pick.any() else 1.0
        out[j] = rms if rms > RESCALE_BEYOND else 1.0
    return out


def serial_evaluator() -> Evaluate:
    """Evaluations in this process, one after the other."""
    return evaluate_batch


def dask_evaluator(client, stop: Stop = never) -> Evaluate:
    """Evaluations on ``client``'s cluster, one task per point (each problem shipped once).

    Raises
    ------
    Interrupted
        When ``stop()`` asks while tasks run (they are cancelled).
    """
    shipped: dict[int, tuple[FitProblem, object]] = {}

    def evaluate(problem: FitProblem, xs: Sequence[np.ndarray]) -> list[np.ndarray]:
        if id(problem) not in shipped:
            shipped[id(problem)] = (problem, client.scatter(problem, broadcast=True))
        future_problem = shipped[id(problem)][1]
        try:
            rows = results_in_order(client, evaluate_batch, [(future_problem, [x]) for x in xs],
                                    stop)
        except Stopped:
            raise Interrupted from None
        return [r[0] for r in rows]
    return evaluate


class _Objective:
    """The optimiser's view: residuals and Jacobian of the fitted coordinates, cached."""

    def __init__(self, problem: FitProblem, evaluate: Evaluate, fitted: np.ndarray,
                 stop: Stop, progress: Callable[[str], None] | None) -> None:
        self.problem, self.evaluate, self.fitted = problem, evaluate, fitted
        self.stop, self.progress = stop, progress
        self.n_evaluations = 0
        self.cache: dict[bytes, np.ndarray] = {}
        self.best: tuple[float, np.ndarray] | None = None
        self.row_weights: np.ndarray | float = 1.0

    def full(self, z: np.ndarray) -> np.ndarray:
        x = np.zeros(len(self.problem.parameters))
        x[self.fitted] = z
        return x

    def run(self, xs: list[np.ndarray]) -> list[np.ndarray]:
        if self.stop():
            raise Interrupted
        todo = [x for x in xs if x.tobytes() not in self.cache]
        if todo:
            for x, r in zip(todo, self.evaluate(self.problem, todo)):
                self.cache[x.tobytes()] = r
                cost = float(r @ r)
                if self.best is None or cost < self.best[0]:
                    self.best = (cost, x.copy())
            self.n_evaluations += len(todo)
        return [self.cache[x.tobytes()] for x in xs]

    def residuals(self, z: np.ndarray) -> np.ndarray:
        r = self.row_weights * self.run([self.full(z)])[0]
        if self.progress is not None:
            self.progress(f"cost {0.5 * float(r @ r):.6g} after {self.n_evaluations} runs")
        return r

    def jacobian_full(self, x: np.ndarray, columns: np.ndarray) -> np.ndarray:
        """Forward differences at ``x`` for the parameters ``columns`` (one batch)."""
        steps = [p.step for p in self.problem.parameters]
        points = [x]
        for i in np.flatnonzero(columns):
            shifted = x.copy()
            shifted[i] += steps[i]
            points.append(shifted)
        r0, *shifted_r = self.run(points)
        J = np.zeros((r0.size, len(steps)))
        for i, r in zip(np.flatnonzero(columns), shifted_r):
            J[:, i] = (r - r0) / steps[i]
        return J * np.reshape(self.row_weights, (-1, 1))

    def jacobian(self, z: np.ndarray) -> np.ndarray:
        return self.jacobian_full(self.full(z), self.fitted)[:, self.fitted]


def _magnitudes(problem: FitProblem, x: np.ndarray) -> np.ndarray:
    """Each parameter's value at ``x`` in units of its scale (for the assessment)."""
    return np.array([abs(p.value(v)) / p.scale for p, v in zip(problem.parameters, x)])


def _staged_start(problem: FitProblem, evaluate: Evaluate, fitted: np.ndarray,
                  bounds: tuple[np.ndarray, np.ndarray], stop: Stop,
                  progress: Callable[[str], None] | None) -> np.ndarray:
    """The estimate after the growing-horizon stages (see the module), from x = 0."""
    horizon_s = max(s.n_ticks for s in problem.data.segments) * problem.data.sampling_time_s
    x = np.zeros(len(problem.parameters))
    fitted = fitted & np.array([p.path.endswith(PHASE_SENSITIVE) for p in problem.parameters])
    if not fitted.any():
        return x
    lo, hi = bounds
    for h in (h for h in STAGE_HORIZONS_S if h < horizon_s):
        stage = _Objective(truncated(problem, h), evaluate, fitted, stop, progress)
        box = (lo[fitted], hi[fitted])
        result = least_squares(stage.residuals, interior_start(x[fitted], box),
                               jac=stage.jacobian, bounds=box, method="trf", x_scale=1.0,
                               ftol=1e-4, xtol=1e-4, max_nfev=STAGE_EVALUATIONS)
        x = stage.full(result.x)
        if progress is not None:
            progress(f"stage of {1e3 * h:.0f} ms: " + ", ".join(
                f"{p.name} {p.value(v):.5g}" for p, v, f in zip(problem.parameters, x, fitted)
                if f))
    return x


def fit(problem: FitProblem, evaluate: Evaluate, *, stop: Stop = never,
        progress: Callable[[str], None] | None = None,
        max_evaluations: int = MAX_EVALUATIONS,
        start_residuals: np.ndarray | None = None) -> FitResult:
    """Calibrate ``problem`` (see the module docstring).

    ``max_evaluations`` bounds each optimiser run's residual evaluations (each Jacobian adds
    one run per fitted parameter).  A parameter that the assessment after a fit finds not
    determined is put back at the spec's value and the others are fitted again.
    ``start_residuals``: the residuals at the base spec if already computed (e.g. in this
    process before a cluster starts, which also compiles the machine code its workers load).
    """
    t0 = time.perf_counter()
    p = len(problem.parameters)
    names = tuple(q.name for q in problem.parameters)
    segments, channels = row_labels(problem.data)
    nuisance = n_nuisance(problem)
    everything = np.ones(p, bool)
    objective = _Objective(problem, evaluate, everything, stop, progress)
    x = x0 = np.zeros(p)
    if start_residuals is not None:
        objective.cache[x0.tobytes()] = np.asarray(start_residuals, dtype=float)
    message = ""
    try:
        J0 = objective.jacobian_full(x0, everything)
        r0 = objective.run([x0])[0]
        unobservable = {q.name: NOT_OBSERVABLE[q.path] for q in problem.parameters
                        if q.path in NOT_OBSERVABLE}
        before = assess(J0, r0, segments, names, n_nuisance=nuisance,
                        candidates=np.array([q.name not in unobservable
                                             for q in problem.parameters]))
        before = replace(before, reasons={**unobservable, **before.reasons})
        fitted = before.determined.copy()
        dropped: dict[str, str] = dict(unobservable)
        lo, hi = bounds_of(problem.parameters)
        scale = None
        if fitted.any():
            x = _staged_start(problem, evaluate, fitted, (lo, hi), stop, progress)
        while True:
            objective.fitted = fitted
            x = np.where(fitted, x, 0.0)
            if fitted.any():
                box = (lo[fitted], hi[fitted])
                result = least_squares(objective.residuals, interior_start(x[fitted], box),
                                       jac=objective.jacobian, bounds=box, method="trf",
                                       x_scale=1.0, ftol=1e-6, xtol=1e-6, gtol=1e-8,
                                       max_nfev=max_evaluations)
                x = objective.full(result.x)
                message = result.message
            J1 = objective.jacobian_full(x, everything)
            r1 = objective.run([x])[0]
            after = assess(J1, objective.row_weights * r1, segments, names, candidates=fitted,
                           n_nuisance=nuisance, magnitudes=_magnitudes(problem, x))
            wild = implausible(problem.parameters, x, after.determined)
            determined = after.determined & ~np.array([q.name in wild for q in
                                                       problem.parameters])
            dropped.update(after.reasons)
            dropped.update(wild)
            if np.array_equal(determined, fitted):
                if scale is not None:
                    break
                scale = channel_scales(r1, channels)
                if (scale == 1.0).all():
                    break
                objective.row_weights = 1.0 / scale[channels]
                continue
            fitted = determined
        after = replace(after, reasons={**dropped, **after.reasons})
    except Interrupted:
        if objective.best is None:
            raise
        x = objective.best[1]
        r1 = objective.cache[x.tobytes()]
        r0 = objective.cache.get(x0.tobytes(), r1)
        idle = assess(np.zeros((r1.size, p)), r1, segments, names, n_nuisance=nuisance)
        return FitResult(x, x != 0.0, r0, r1, idle, idle, "interrupted",
                         "stopped on request; the best point so far is kept",
                         objective.n_evaluations, time.perf_counter() - t0)
    # The twin refined: the full ERLS on a mesh twice as fine (for the modal twin its
    # reduction is part of its discretisation, and the shift says what it costs).
    refined = replace(problem, mesh=tuple(2 * n for n in problem.mesh), model="erls")
    w = objective.row_weights
    shift = mesh_shift(J1, w * r1, w * residual_vector(refined, x), after.determined)
    after = replace(after, mesh_shift_x=shift)
    return FitResult(x, fitted, r0, r1, before, after, "completed", message,
                     objective.n_evaluations + 1, time.perf_counter() - t0,
                     np.ones(3) if scale is None else scale)
