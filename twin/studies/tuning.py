"""Robust gain tuning: CMA-ES on the worst settling time over a set of plants, under constraints.

A design (a set of gains) is judged on every plant of the robust set (:func:`judge`): its score
is the worst settling time when it meets the constraints on every plant -- overshoot below the
limit, the torque the controller asks for below the motor's limit (the delivered torque is
clipped there, so only the demand shows a design that saturates the drive), no limit cycle
(:mod:`twin.studies.criteria`), a completed run that settles -- and otherwise
:data:`INFEASIBLE_S` plus the summed relative violations, so that every feasible design beats
every infeasible one and infeasible ones are still ranked.

Why CMA-ES (the ``cma`` package) rather than Optuna: the problem is a few continuous gains in a
box with a non-smooth (worst case, settling band crossings) objective; CMA-ES is invariant to
the gains' scales, needs no model of the objective, and asks a whole population per generation,
which is exactly one batch of independent Dask tasks; ``cma`` is one small maintained package
with no storage or service.  Optuna's strengths (mixed and categorical spaces, pruning,
a database for distributed trials) are not needed here, and its own CMA sampler wraps the same
algorithm.  The box is handled by reflecting CMA-ES's unbounded coordinates into [0, 1]
(:func:`reflect`), which also works for a single gain (``cma``'s own bound handling needs two).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from twin.loop.experiments import Stop, never
from twin.studies.tune_file import Constraints, TuneProblem

INFEASIBLE_S = 10.0          # above any settling time of the 1.5 s experiment
Rows = list[dict[str, Any]]
Evaluate = Callable[[list[dict[str, float]]], list[Rows]]
"""Gains of each candidate -> its rows, one per plant of the robust set."""


@dataclass(frozen=True)
class Verdict:
    """A design over a set of plants: worst cases (times in s, overshoot %, torque N m)."""

    worst_settling_s: float
    worst_overshoot_pct: float
    worst_peak_torque_nm: float
    worst_demand_nm: float
    limit_cycle: bool
    n_failed: int
    n_plants: int
    violation: float

    @property
    def feasible(self) -> bool:
        return self.violation == 0.0

    @property
    def score(self) -> float:
        """The worst settling time if feasible, else :data:`INFEASIBLE_S` + violation."""
        return self.worst_settling_s if self.feasible else INFEASIBLE_S + self.violation


def _worst(rows: Rows, key: str) -> float:
    values = [r[key] for r in rows if r["status"] == "ok"]
    return max(values) if values and not any(math.isnan(v) for v in values) else math.nan


def judge(rows: Rows, n_plants: int, overshoot_limit_pct: float, torque_limit_nm: float
          ) -> Verdict:
    """The verdict on one design from its rows (a missing row counts as a failed run).

    Each failed run, run that never settles or limit cycle adds 1 to the violation; an
    overshoot or a torque demand at or above its limit adds its relative excess (plus 1e-9, so
    that equality is a violation: the constraints are strict).
    """
    violation = float(n_plants - len(rows))
    for r in rows:
        if r["status"] != "ok":
            violation += 1.0
            continue
        violation += float(not math.isfinite(r["settling_time_s"])) + float(r["limit_cycle"])
        for value, limit in ((r["overshoot_pct"], overshoot_limit_pct),
                             (r["peak_demand_nm"], torque_limit_nm)):
            if value >= limit:
                violation += 1e-9 + (value - limit) / limit
    ok = [r for r in rows if r["status"] == "ok"]
    return Verdict(_worst(rows, "settling_time_s"), _worst(rows, "overshoot_pct"),
                   _worst(rows, "peak_torque_nm"), _worst(rows, "peak_demand_nm"),
                   any(r["limit_cycle"] for r in ok), n_plants - len(ok), n_plants, violation)


def design_verdict(rows: Rows, n_plants: int, c: Constraints) -> Verdict:
    """Judged against the optimiser's limits (the overshoot limit less its margin)."""
    return judge(rows, n_plants, c.design_overshoot_pct, c.max_peak_torque_nm)


def check_verdict(rows: Rows, n_plants: int, c: Constraints) -> Verdict:
    """Judged against the constraints themselves."""
    return judge(rows, n_plants, c.max_overshoot_pct, c.max_peak_torque_nm)


def reflect(x: Sequence[float]) -> np.ndarray:
    """Unbounded coordinates folded into [0, 1] (a mirror at every integer)."""
    y = np.mod(np.asarray(x, float), 2.0)
    return np.where(y > 1.0, 2.0 - y, y)


@dataclass(frozen=True)
class Candidate:
    """One evaluated design: generation (0: the start), index, gains, verdict, rows."""

    generation: int
    index: int
    gains: dict[str, float]
    verdict: Verdict
    rows: Rows


@dataclass
class TuneResult:
    """The start, the best design found, every candidate, and why the search ended."""

    start: Candidate
    best: Candidate
    candidates: list[Candidate] = field(default_factory=list)
    n_generations: int = 0
    stop_reason: str = ""
    interrupted: bool = False


def tune(problem: TuneProblem, evaluate: Evaluate, *, stop: Stop = never,
         on_generation: Callable[[int, Candidate], None] | None = None) -> TuneResult:
    """Minimise the worst settling time over ``problem.plants`` by CMA-ES from the spec's gains.

    ``evaluate`` runs every candidate of a generation on every plant (the caller decides where:
    Dask tasks, or this process).  The best candidate is the lowest score seen, the start
    included, so the result is never worse than the spec's gains.
    """
    import cma

    n = len(problem.plants)
    c = problem.constraints
    start_rows = evaluate([problem.start])[0]
    start = Candidate(0, 0, problem.start, design_verdict(start_rows, n, c), start_rows)
    result = TuneResult(start, start, [start])
    opt = problem.optimizer
    x0 = [g.normalised(g.start) for g in problem.gains]
    es = cma.CMAEvolutionStrategy(x0, opt.sigma0, {"popsize": opt.population, "seed": opt.seed,
                                                   "maxiter": opt.max_generations,
                                                   "verbose": -9})
    while not es.stop():
        if stop():
            result.interrupted = True
            break
        genotypes = es.ask()
        gains = [problem.gain_values(reflect(x)) for x in genotypes]
        generation = result.n_generations + 1
        candidates = [Candidate(generation, i, g, design_verdict(rows, n, c), rows)
                      for i, (g, rows) in enumerate(zip(gains, evaluate(gains)))]
        es.tell(genotypes, [cand.verdict.score for cand in candidates])
        result.candidates += candidates
        result.n_generations = generation
        result.best = min([result.best, *candidates], key=lambda cand: cand.verdict.score)
        if on_generation is not None:
            on_generation(generation, result.best)
    result.stop_reason = ("interrupted" if result.interrupted
                          else ", ".join(f"{k} {v}" for k, v in es.stop().items()))
    return result


def generation_table(result: TuneResult) -> list[dict[str, Any]]:
    """Per generation: its best and median score, the best so far, feasible candidates."""
    out, best = [], math.inf
    for g in range(result.n_generations + 1):
        scores = [cand.verdict.score for cand in result.candidates if cand.generation == g]
        best = min(best, *scores)
        out.append({"generation": g, "best_s": min(scores), "median_s": float(np.median(scores)),
                    "best_so_far_s": best,
                    "n_feasible": sum(s < INFEASIBLE_S for s in scores), "n": len(scores)})
    return out
