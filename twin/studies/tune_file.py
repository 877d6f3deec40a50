"""A tuning file: which controller gains, within which bounds, robust over which plants.

Read with :mod:`model_builder.tables` (``docs/studies.md`` has the full reference)::

    name = "robust-gains"
    spec = "my-linkage.toml"            # optional; default: the prototype (the paper's gains)

    [experiment]                        # as in a study; kind must be "step"
    mesh = [2, 3, 3]

    [gains]                             # any subset of Kp, Kd, Ki, Kc1, Kc3: [low, high]
    kp_nm_per_sector = [240e-6, 1200e-6]
    kd_nm_s_per_sector = [70e-6, 400e-6]

    [constraints]                       # optional; these are the defaults
    max_overshoot_pct = 15.0
    max_peak_torque_nm = 11.0
    overshoot_margin_pct = 0.0          # the optimiser keeps this much below the limit

    [plants]                            # the robust set: the nominal spec + n_plants draws
    n_plants = 6
    seed = 2003
    [plants.parameters."links.follower.flexural_stiffness_nm2"]
    distribution = "uniform"            # Monte Carlo parameters, as in a study
    relative = [-0.1, 0.1]

    [optimizer]                         # CMA-ES (the ``cma`` package)
    population = 8
    max_generations = 10
    sigma0 = 0.25                       # initial step, as a fraction of each gain's range
    seed = 1

    [check]
    exudyn_plants = "nominal"           # re-check on Exudyn: the nominal plant, or "all"
    exudyn_mesh = [8, 11, 13]           # default: the spec's Exudyn mesh

The starting point is the base spec's gains (the paper's, on the prototype); it must lie within
the bounds.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from model_builder.errors import SpecError
from model_builder.tables import TableReader
from twin.studies.document import Number
from twin.studies.plan import (Distribution, StudyFile, base_number, check_values,
                               draw_parameters, read_distributions, read_head, run_seed)

GAINS = ("kp_nm_per_sector", "kd_nm_s_per_sector", "ki_nm_per_sector_s", "kc1_nm2", "kc3_nm2")
"""The gains ``twin tune`` may vary: Kp, Kd, Ki, Kc1, Kc3 of the ``[controller]`` table."""
EXUDYN_PLANTS = ("nominal", "all")
_TOP = ("name", "description", "spec", "experiment", "gains", "constraints", "plants",
        "optimizer", "check")


@dataclass(frozen=True)
class Gain:
    """A tuned gain: its ``[controller]`` field, bounds and the spec's value (the start)."""

    name: str
    low: float
    high: float
    start: float

    @property
    def path(self) -> str:
        return f"controller.{self.name}"

    def value(self, x: float) -> float:
        """The gain at normalised coordinate ``x`` in [0, 1]."""
        return self.low + x * (self.high - self.low)

    def normalised(self, value: float) -> float:
        return (value - self.low) / (self.high - self.low)


@dataclass(frozen=True)
class Constraints:
    """What a design must do on every plant (overshoot in % of the step, torque in N m)."""

    max_overshoot_pct: float = 15.0
    max_peak_torque_nm: float = 11.0
    overshoot_margin_pct: float = 0.0

    @property
    def design_overshoot_pct(self) -> float:
        """The overshoot the optimiser aims below."""
        return self.max_overshoot_pct - self.overshoot_margin_pct


@dataclass(frozen=True)
class Optimizer:
    """CMA-ES settings: population, generations, initial step (fraction of range), seed."""

    population: int = 8
    max_generations: int = 10
    sigma0: float = 0.25
    seed: int = 1


@dataclass(frozen=True)
class TuneProblem(StudyFile):
    """A checked tuning file: the fields of :class:`~twin.studies.plan.StudyFile`, then the
    problem.

    Attributes
    ----------
    plants : tuple of dict
        The robust set: the nominal spec (no change) first, then the drawn plants (path ->
        value).
    plant_seeds : tuple of int
        The seed of each plant (0 for the nominal one).
    """

    gains: tuple[Gain, ...]
    constraints: Constraints
    plant_parameters: tuple[Distribution, ...]
    plants: tuple[dict[str, Number], ...]
    plant_seeds: tuple[int, ...]
    optimizer: Optimizer
    exudyn_plants: str
    exudyn_mesh: tuple[int, int, int] | None

    def gain_values(self, x) -> dict[str, float]:
        """Normalised coordinates -> ``{"controller.<gain>": value}``."""
        return {g.path: g.value(float(xi)) for g, xi in zip(self.gains, x)}

    @property
    def start(self) -> dict[str, float]:
        """The spec's gains (the paper's on the prototype)."""
        return {g.path: g.start for g in self.gains}


def load_tune(path: str | Path, spec: str | Path | None = None) -> TuneProblem:
    """Read and check a tuning file; ``spec`` replaces its base spec.

    Raises
    ------
    SpecError
        Naming the first wrong field (an unknown gain, bounds that do not hold the spec's
        value, an unknown plant parameter path, ...).
    """
    head = read_head(path, spec, _TOP)
    top, source, document, spec_source = (head.top, head.top.source, head.document,
                                          head.file.spec_source)
    if head.file.experiment.kind != "step":
        raise top.error("experiment.kind", f"expected \"step\" (gains are tuned on the step "
                        f"experiment), got {head.file.experiment.kind!r}")
    gains = _gains(top.sub("gains"), document, spec_source)
    constraints = _constraints(top)
    plants_table = top.sub("plants", ["n_plants", "seed", "parameters"])
    n_plants = plants_table.integer("n_plants", minimum=0, maximum=1000)
    plant_seed = plants_table.integer("seed", minimum=0, default=0)
    distributions = (read_distributions(plants_table.sub("parameters"), document, spec_source)
                     if plants_table.has("parameters") else ())
    if n_plants and not distributions:
        raise plants_table.error("parameters", f"n_plants = {n_plants} needs at least one "
                                 f"parameter to draw, got none")
    seeds = tuple(run_seed(plant_seed, j) for j in range(n_plants))
    plants = ({}, *(dict(draw_parameters(distributions, s)) for s in seeds))
    exudyn_plants, exudyn_mesh = _check(top)
    problem = TuneProblem(**head.fields(), gains=gains, constraints=constraints,
                          plant_parameters=distributions, plants=plants,
                          plant_seeds=(0, *seeds), optimizer=_optimizer(top),
                          exudyn_plants=exudyn_plants, exudyn_mesh=exudyn_mesh)
    for plant in problem.plants:
        check_values(document, {**plant, **problem.start}, source)
    return problem


def _gains(r: TableReader, document: dict[str, Any], spec_source: str) -> tuple[Gain, ...]:
    r.only(GAINS)
    if not r.table:
        raise SpecError(r.prefix, f"expected at least one of {', '.join(GAINS)}, got none",
                        r.source)
    gains = []
    for name in r.table:
        bounds = r.value(name, list)
        if (len(bounds) != 2 or not all(isinstance(b, (int, float)) and not isinstance(b, bool)
                                        for b in bounds) or not 0.0 <= bounds[0] < bounds[1]):
            raise r.error(name, f"expected [low, high] with 0 <= low < high, got {bounds!r}")
        start = float(base_number(r, f"controller.{name}", document, spec_source))
        if not bounds[0] <= start <= bounds[1]:
            raise r.error(name, f"expected bounds that hold the spec's value {start:g} (the "
                          f"start), got {bounds!r}")
        gains.append(Gain(name, float(bounds[0]), float(bounds[1]), start))
    return tuple(gains)


def _constraints(top: TableReader) -> Constraints:
    if not top.has("constraints"):
        return Constraints()
    r = top.sub("constraints", ["max_overshoot_pct", "max_peak_torque_nm",
                                "overshoot_margin_pct"])
    c = Constraints(r.number("max_overshoot_pct", positive=True, default=15.0),
                    r.number("max_peak_torque_nm", positive=True, default=11.0),
                    r.number("overshoot_margin_pct", minimum=0.0, default=0.0))
    if c.overshoot_margin_pct >= c.max_overshoot_pct:
        raise r.error("overshoot_margin_pct", f"expected less than max_overshoot_pct "
                      f"({c.max_overshoot_pct:g}), got {c.overshoot_margin_pct:g}")
    return c


def _optimizer(top: TableReader) -> Optimizer:
    if not top.has("optimizer"):
        return Optimizer()
    r = top.sub("optimizer", ["population", "max_generations", "sigma0", "seed"])
    return Optimizer(r.integer("population", minimum=2, maximum=1000, default=8),
                     r.integer("max_generations", minimum=1, maximum=10_000, default=10),
                     r.number("sigma0", positive=True, maximum=1.0, default=0.25),
                     r.integer("seed", minimum=1, maximum=2**31 - 1, default=1))


def _check(top: TableReader) -> tuple[str, tuple[int, int, int] | None]:
    if not top.has("check"):
        return "nominal", None
    r = top.sub("check", ["exudyn_plants", "exudyn_mesh"])
    return (r.choice("exudyn_plants", EXUDYN_PLANTS, default="nominal"),
            r.mesh("exudyn_mesh") if r.has("exudyn_mesh") else None)
