"""``twin tune`` on Dask: every (candidate, plant) run one task, the Exudyn re-check, the outputs.

The evaluations use the study's task (:func:`twin.studies.task.run_batch`) with the gains set
like any other spec number (``controller.kp_nm_per_sector`` ...), so a tuning row is a study row.
"""

from __future__ import annotations

import io
import tomllib
from dataclasses import asdict, replace
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
from matplotlib.figure import Figure

from twin.loop.experiments import Stop, never
from twin.studies.document import toml_text, with_numbers
from twin.studies.plan import RunSpec
from twin.studies.runner import execute
from twin.studies.store import atomic_write, result_schema
from twin.studies.tune_file import TuneProblem
from twin.studies.tuning import (INFEASIBLE_S, Candidate, Evaluate, Rows, TuneResult,
                                 check_verdict, generation_table)


def plant_runs(problem: TuneProblem, designs: list[dict[str, float]],
               plants: range | None = None) -> list[RunSpec]:
    """Run ``i * n + j``: design i on plant j (``plants``: which of the robust set)."""
    plants = plants if plants is not None else range(len(problem.plants))
    n = len(problem.plants)
    return [RunSpec(i * n + j, problem.plant_seeds[j],
                    tuple({**problem.plants[j], **gains}.items()))
            for i, gains in enumerate(designs) for j in plants]


def run_designs(client, problem: TuneProblem, designs: list[dict[str, float]], *,
                engine: str | None = None, plants: range | None = None, stop: Stop = never
                ) -> list[Rows]:
    """Every design on the chosen plants, one Dask task per run; rows per design in plant
    order (a lost or unfinished run is missing)."""
    experiment = problem.experiment
    if engine == "exudyn":
        experiment = replace(experiment, engine="exudyn", mesh=problem.exudyn_mesh, modes=False)
    found: dict[int, dict[str, Any]] = {}
    execute(client, experiment, problem.spec_text, problem.spec_sha256,
            plant_runs(problem, designs, plants), 1,
            lambda rows: found.update({r["run_id"]: r for r in rows}), stop)
    n = len(problem.plants)
    return [[found[k] for k in sorted(found) if k // n == i] for i in range(len(designs))]


def dask_evaluator(client, problem: TuneProblem, stop: Stop = never) -> Evaluate:
    """The :data:`~twin.studies.tuning.Evaluate` of :func:`~twin.studies.tuning.tune` on
    ``client``'s cluster."""
    def evaluate(designs: list[dict[str, float]]) -> list[Rows]:
        return run_designs(client, problem, designs, stop=stop)
    return evaluate


def tuned_spec_text(problem: TuneProblem, gains: dict[str, float], result_note: str) -> str:
    """The base spec with the tuned gains, as TOML (the original's comments are not kept)."""
    document = with_numbers(tomllib.loads(problem.spec_text), gains)
    header = (f"# Written by twin tune from {problem.source} (base spec {problem.spec_source}):"
              f"\n# {result_note}\n# The base spec's comments are not kept; every value is "
              f"its own but the tuned [controller] gains.\n\n")
    return header + toml_text(document)


def evaluations_table(problem: TuneProblem, result: TuneResult) -> pa.Table:
    """Every run of the search, with its generation and candidate index."""
    paths = [p.path for p in problem.plant_parameters] + [g.path for g in problem.gains]
    schema = result_schema(paths)
    schema = schema.append(pa.field("generation", pa.int64())).append(
        pa.field("candidate", pa.int64()))
    rows = [{**r, "generation": cand.generation, "candidate": cand.index}
            for cand in result.candidates for r in cand.rows]
    return pa.Table.from_pylist(rows, schema=schema)


def convergence_figure(problem: TuneProblem, result: TuneResult, path: Path) -> Path:
    """Worst settling time of every candidate per generation, the best so far, the start; and
    the best design's gains (normalised to their bounds) as the search went."""
    table = generation_table(result)
    fig = Figure(figsize=(9.0, 6.5), layout="constrained")
    ax, bx = fig.add_subplot(2, 1, 1), fig.add_subplot(2, 1, 2)
    feasible = [(c.generation, c.verdict.score) for c in result.candidates
                if c.verdict.score < INFEASIBLE_S]
    n_infeasible = len(result.candidates) - len(feasible)
    if feasible:
        ax.plot(*zip(*feasible), ".", color="tab:gray", ms=5, label="candidate (feasible)")
    gens = [row["generation"] for row in table]
    best = [row["best_so_far_s"] if row["best_so_far_s"] < INFEASIBLE_S else np.nan
            for row in table]
    ax.plot(gens, best, "-o", ms=3, color="tab:blue", lw=1.6, label="best so far")
    start = result.start.verdict
    if np.isfinite(start.worst_settling_s):
        ax.axhline(start.worst_settling_s, color="black", ls="--", lw=1.0,
                   label=f"start (spec's gains): {start.worst_settling_s:.3f} s"
                         + ("" if start.feasible else ", outside the design limits"))
    ax.set_xlabel("generation (0: the spec's gains)")
    ax.set_ylabel(f"worst settling time over {len(problem.plants)} plants (s)")
    ax.set_title(f"{problem.name}: CMA-ES, {len(result.candidates)} designs "
                 f"({n_infeasible} infeasible, not drawn)", fontsize=10)
    ax.legend(fontsize=8)
    best_so_far: list[Candidate] = []
    for g in gens:
        pool = [c for c in result.candidates if c.generation <= g]
        best_so_far.append(min(pool, key=lambda c: c.verdict.score))
    for gain in problem.gains:
        bx.plot(gens, [gain.normalised(c.gains[gain.path]) for c in best_so_far], "-o", ms=3,
                label=f"{gain.name} [{gain.low:g}, {gain.high:g}]")
    bx.set_ylim(-0.05, 1.05)
    bx.set_xlabel("generation")
    bx.set_ylabel("best design's gain (0 = low, 1 = high bound)")
    bx.legend(fontsize=8)
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=110)
    return atomic_write(path, buffer.getvalue())


def verdict_json(rows: Rows, problem: TuneProblem, n_plants: int) -> dict[str, Any]:
    """A design against the constraints themselves (no margin), on ``n_plants`` plants."""
    v = check_verdict(rows, n_plants, problem.constraints)
    return {"meets_constraints": v.feasible, "worst_settling_time_s": v.worst_settling_s,
            "worst_overshoot_pct": v.worst_overshoot_pct,
            "worst_peak_torque_nm": v.worst_peak_torque_nm,
            "worst_peak_demand_nm": v.worst_demand_nm, "limit_cycle": v.limit_cycle,
            "n_failed": v.n_failed, "n_plants": n_plants,
            "settling_time_s": [r["settling_time_s"] for r in rows],
            "overshoot_pct": [r["overshoot_pct"] for r in rows]}


def tune_summary(problem: TuneProblem, result: TuneResult, exudyn: list[Rows] | None,
                 wall_time_s: float) -> dict[str, Any]:
    """The ``twin tune`` summary: gains, the start and the tuned design on the robust set
    (ERLS) and on Exudyn, the search's course."""
    n = len(problem.plants)
    summary: dict[str, Any] = {
        "tune": problem.name, "source": problem.source, "spec": problem.spec_source,
        "status": "interrupted" if result.interrupted else "completed",
        "gains": {g.name: {"start": result.start.gains[g.path],
                           "tuned": result.best.gains[g.path], "low": g.low, "high": g.high}
                  for g in problem.gains},
        "constraints": asdict(problem.constraints),
        "erls": {"n_plants": n, "start": verdict_json(result.start.rows, problem, n),
                 "tuned": verdict_json(result.best.rows, problem, n)},
        "exudyn": None, "optimizer": asdict(problem.optimizer),
        "n_generations": result.n_generations, "n_designs": len(result.candidates),
        "n_runs": sum(len(c.rows) for c in result.candidates),
        "stop_reason": result.stop_reason, "generations": generation_table(result),
        "wall_time_s": wall_time_s}
    if exudyn is not None:
        k = n if problem.exudyn_plants == "all" else 1
        summary["exudyn"] = {"plants": problem.exudyn_plants,
                             "mesh": problem.exudyn_mesh,
                             "start": verdict_json(exudyn[0], problem, k),
                             "tuned": verdict_json(exudyn[1], problem, k)}
    return summary


def tuned_meets_constraints(summary: dict[str, Any]) -> bool:
    """The tuned design meets the constraints on every plant (ERLS) and on Exudyn."""
    exudyn = summary["exudyn"]
    return (summary["erls"]["tuned"]["meets_constraints"] and exudyn is not None
            and exudyn["tuned"]["meets_constraints"])
