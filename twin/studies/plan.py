"""A study file: a base spec, the uncertain numbers, how they are sampled, and the experiment.

Read with :mod:`model_builder.tables` (every field checked, unknown keys refused).  The format
(``docs/studies.md`` has the full reference)::

    name = "follower-ej"
    spec = "my-linkage.toml"        # optional, relative to this file; default: the prototype

    [experiment]                    # all optional
    kind = "step"                   # "step" (closed loop, Table 4) or "modes" (modes only)
    engine = "erls"                 # or "exudyn"
    mesh = [2, 3, 3]                # default: the spec's mesh of that engine

    [sampling]
    method = "grid"                 # every combination; or "monte_carlo" with n_runs draws
    seed = 2003

    [parameters."links.follower.flexural_stiffness_nm2"]   # any number of the spec, by path
    relative = [-0.1, 0.1]          # grid: base * (1 + x), n values from -10 % to +10 %
    n = 16

A run is one point of the plan (:class:`RunSpec`): an id (its place in the plan), a seed, and
the value of every parameter.  The seed of run ``i`` is drawn from ``SeedSequence(seed,
spawn_key=(i,))``; in a Monte Carlo study the run's values are ``numpy.random.default_rng(seed)``
draws in the order the parameters appear in the file, so a row's seed alone reproduces it.
"""

from __future__ import annotations

import json
import math
import re
from dataclasses import asdict, dataclass
from dataclasses import fields as dataclass_fields
from pathlib import Path
from typing import Any

import numpy as np

from model_builder.engines import ENGINES
from model_builder.errors import SpecError
from model_builder.engines import CRANK_CASES
from model_builder.spec import DEFAULT_SPEC_PATH
from model_builder.spec_text import text_sha256
from model_builder.tables import TableReader, read_toml
from twin.loop.configuration import load_configuration
from twin.studies.document import (Number, configuration_from_text, number_at, toml_text,
                                   with_numbers)

EXPERIMENT_KINDS = ("step", "modes")
METHODS = ("grid", "monte_carlo")
DISTRIBUTIONS = ("uniform", "normal")
MAX_RUNS = 1_000_000
_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]*$")
_TOP = ("name", "description", "spec", "experiment", "sampling", "execution", "parameters")
_EXPERIMENT = ("kind", "engine", "mesh", "vibration_control", "modes", "modes_alpha_deg",
               "crank")


@dataclass(frozen=True)
class Experiment:
    """What one run does.

    Attributes
    ----------
    kind : {"step", "modes"}
        ``"step"``: the paper's closed-loop step (:func:`twin.loop.experiments.run_step`), Table 4
        features; ``"modes"``: only the linearised modes (cheap, no time integration).
    engine : {"erls", "exudyn"}
    mesh : tuple of int or None
        Elements per link; None: the spec's mesh of ``engine``.
    vibration_control : bool
        Kc1, Kc3 on (step only).
    modes : bool
        Also compute the modes in a step run.
    modes_alpha_deg : float
        Crank angle of the static equilibrium the modes are linearised about (deg).
    crank : {"free", "locked"}
        Motor torque held (the controlled case) or crank angle held, for the modes.
    """

    kind: str = "step"
    engine: str = "erls"
    mesh: tuple[int, int, int] | None = None
    vibration_control: bool = True
    modes: bool = True
    modes_alpha_deg: float = 0.0
    crank: str = "free"


@dataclass(frozen=True)
class GridAxis:
    """A parameter of a grid study: the number at ``path`` takes each of ``values``."""

    path: str
    base: Number
    values: tuple[Number, ...]


@dataclass(frozen=True)
class Distribution:
    """A parameter of a Monte Carlo study.

    ``kind`` "uniform": uniform on [a, b]; "normal": mean a, standard deviation b.
    """

    path: str
    base: Number
    kind: str
    a: float
    b: float

    def draw(self, rng: np.random.Generator) -> float:
        if self.kind == "uniform":
            return float(rng.uniform(self.a, self.b))
        return float(rng.normal(self.a, self.b))


@dataclass(frozen=True)
class RunSpec:
    """One point of a plan: its id, its seed and the value of each parameter (path, value)."""

    run_id: int
    seed: int
    parameters: tuple[tuple[str, Number], ...]

    def values(self) -> dict[str, Number]:
        return dict(self.parameters)


@dataclass(frozen=True)
class StudyFile:
    """What a study file and a tuning file both are (:class:`Study`,
    :class:`~twin.studies.tune_file.TuneProblem`).

    Attributes
    ----------
    name, description, source : str
        Its name, description and file.
    spec_source, spec_text : str
        The base spec's file and text (the text is what every run starts from).
    experiment : Experiment
    """

    name: str
    description: str
    source: str
    spec_source: str
    spec_text: str
    experiment: Experiment

    @property
    def spec_sha256(self) -> str:
        return text_sha256(self.spec_text)


@dataclass(frozen=True)
class Study(StudyFile):
    """A checked study file: the fields of :class:`StudyFile`, then its plan.

    Attributes
    ----------
    method : {"grid", "monte_carlo"}
    seed : int
    parameters : tuple of GridAxis or Distribution
        In the file's order.
    n_runs : int
    runs_per_task : int or None
        Runs batched into one Dask task; None: chosen from the cluster's size.
    """

    method: str
    seed: int
    parameters: tuple[GridAxis | Distribution, ...]
    n_runs: int
    runs_per_task: int | None

    @property
    def parameter_paths(self) -> tuple[str, ...]:
        return tuple(p.path for p in self.parameters)

    def run(self, run_id: int) -> RunSpec:
        """Run ``run_id`` of the plan (a grid is ordered like ``itertools.product``)."""
        seed = run_seed(self.seed, run_id)
        if self.method == "grid":
            shape = tuple(len(axis.values) for axis in self.parameters)
            index = np.unravel_index(run_id, shape)
            return RunSpec(run_id, seed, tuple((axis.path, axis.values[int(i)])
                                               for axis, i in zip(self.parameters, index)))
        return RunSpec(run_id, seed, draw_parameters(self.parameters, seed))

    def runs(self) -> list[RunSpec]:
        """Every run of the plan, in run-id order."""
        return [self.run(i) for i in range(self.n_runs)]

    def plan_sha256(self) -> str:
        """Hash of what decides the results: the spec, the experiment and every run's values."""
        plan = {"spec_sha256": self.spec_sha256, "experiment": asdict(self.experiment),
                "runs": [[r.run_id, r.seed, r.parameters] for r in self.runs()]}
        return text_sha256(json.dumps(plan, sort_keys=True))


def run_seed(seed: int, run_id: int) -> int:
    """The seed of run ``run_id``: ``SeedSequence(seed, spawn_key=(run_id,))``, one 32-bit
    word."""
    return int(np.random.SeedSequence(seed, spawn_key=(run_id,)).generate_state(1)[0])


def draw_parameters(distributions: tuple[Distribution, ...], seed: int
                    ) -> tuple[tuple[str, float], ...]:
    """One Monte Carlo point: ``default_rng(seed)`` draws in the order given."""
    rng = np.random.default_rng(seed)
    return tuple((d.path, d.draw(rng)) for d in distributions)


# --- reading ----------------------------------------------------------------------------------

@dataclass(frozen=True)
class FileHead:
    """What a study or tuning file starts with: its top table (only ``allowed`` keys), its
    base spec (path, parsed document) checked as a configuration, and the
    :class:`StudyFile` of both."""

    top: TableReader
    spec_path: Path
    document: dict[str, Any]
    file: StudyFile

    def fields(self) -> dict[str, Any]:
        """The :class:`StudyFile` fields by name, to build a study or a tuning problem."""
        return {f.name: getattr(self.file, f.name) for f in dataclass_fields(StudyFile)}


def read_head(path: str | Path, spec: str | Path | None, allowed: tuple[str, ...]
              ) -> FileHead:
    """The :class:`FileHead` of the file at ``path``; ``spec`` replaces its base spec.

    Raises
    ------
    SpecError
        Naming the first wrong field of the file's top table, experiment or base spec.
    """
    data, source = read_toml(path)
    top = TableReader(data, "", source)
    top.only(allowed)
    spec_path = Path(spec) if spec is not None else spec_path_of(top, Path(path))
    document, spec_source = read_toml(spec_path)
    load_configuration(spec_path)
    experiment = read_experiment(top.sub("experiment") if top.has("experiment")
                                 else TableReader({}, "experiment", source))
    shared = StudyFile(read_name(top), top.value("description", str, default=""), source,
                       spec_source, spec_path.read_text(encoding="utf-8-sig"), experiment)
    return FileHead(top, spec_path, document, shared)


def load_study(path: str | Path, spec: str | Path | None = None) -> Study:
    """Read and check a study file; ``spec`` replaces the file's base spec.

    Raises
    ------
    SpecError
        Naming the first wrong field of the study (an unknown parameter path among them) or of
        the base spec.
    """
    head = read_head(path, spec, _TOP)
    top, source, document, spec_source = (head.top, head.top.source, head.document,
                                          head.file.spec_source)
    sampling = (top.sub("sampling", ["method", "seed", "n_runs"]) if top.has("sampling")
                else TableReader({}, "sampling", source))
    method = sampling.choice("method", METHODS, default="grid")
    seed = sampling.integer("seed", minimum=0, default=0)
    parameters = top.sub("parameters")
    if not parameters.table:
        raise top.error("parameters", "expected at least one parameter table, got none")
    if method == "grid":
        if sampling.has("n_runs"):
            raise sampling.error("n_runs", "a grid runs every combination: remove n_runs, or "
                                 "use method = \"monte_carlo\"")
        axes = tuple(read_grid_axis(parameter_reader(parameters, p), p, document, spec_source)
                     for p in parameters.table)
        n_runs = math.prod(len(a.values) for a in axes)
        if n_runs > MAX_RUNS:
            raise top.error("parameters", f"expected at most {MAX_RUNS} runs, got {n_runs}")
        params: tuple[GridAxis | Distribution, ...] = axes
    else:
        n_runs = sampling.integer("n_runs", minimum=1, maximum=MAX_RUNS)
        params = read_distributions(parameters, document, spec_source)
    execution = top.sub("execution", ["runs_per_task"]) if top.has("execution") else None
    per_task = (execution.integer("runs_per_task", minimum=1, maximum=10_000, default=None)
                if execution is not None else None)
    study = Study(**head.fields(), method=method, seed=seed, parameters=params, n_runs=n_runs,
                  runs_per_task=per_task)
    check_values(document, study.run(0).values(), source)
    return study


def read_name(top: TableReader) -> str:
    """The file's ``name``: letters, digits, ``.``, ``_``, ``-`` (it names the output folder)."""
    name = top.value("name", str)
    if not _NAME.match(name):
        raise top.error("name", f"expected letters, digits, '.', '_' or '-' (it names the "
                        f"output folder), got {name!r}")
    return name


def check_values(document: dict[str, Any], values: dict[str, Number], source: str) -> None:
    """Read the spec with ``values`` set (a value of the wrong type is found before any run).

    Raises
    ------
    SpecError
        Naming the spec field, from ``source`` (the study or tune file).
    """
    configuration_from_text(toml_text(with_numbers(document, values)),
                            f"{source} (the spec with its values set)")


def spec_path_of(top: TableReader, file_path: Path) -> Path:
    """The base spec a study or tuning file names (``spec``, relative to that file), else the
    prototype."""
    if not top.has("spec"):
        return DEFAULT_SPEC_PATH
    given = Path(top.value("spec", str))
    resolved = given if given.is_absolute() else file_path.parent / given
    if not resolved.is_file():
        raise top.error("spec", f"expected a spec file (relative to {file_path.name}), got "
                        f"{str(given)!r}: no such file {str(resolved)!r}")
    return resolved


def read_experiment(r: TableReader) -> Experiment:
    """The ``[experiment]`` table (every field optional)."""
    r.only(_EXPERIMENT)
    return Experiment(
        kind=r.choice("kind", EXPERIMENT_KINDS, default="step"),
        engine=r.choice("engine", ENGINES, default="erls"),
        mesh=r.mesh("mesh") if r.has("mesh") else None,
        vibration_control=r.value("vibration_control", bool, default=True),
        modes=r.value("modes", bool, default=True),
        modes_alpha_deg=r.number("modes_alpha_deg", minimum=-180.0, maximum=180.0,
                                 default=0.0),
        crank=r.choice("crank", CRANK_CASES, default="free"))


def parameter_reader(parameters: TableReader, path: str) -> TableReader:
    """The reader of ``[parameters."path"]`` (its messages name the quoted path)."""
    return TableReader(parameters.table[path], f'{parameters.prefix}."{path}"',
                       parameters.source)


def base_number(r: TableReader, path: str, document: dict[str, Any], spec_source: str
                ) -> Number:
    """The spec's number at ``path``; an unknown path is refused naming it."""
    try:
        return number_at(document, path)
    except SpecError as exc:
        raise SpecError(r.prefix, f"{exc.problem} (spec {spec_source})", r.source) from None


def read_grid_axis(r: TableReader, path: str, document: dict[str, Any], spec_source: str
                   ) -> GridAxis:
    """A grid parameter: ``values = [...]``, or ``range``/``relative`` = [lo, hi] with ``n``."""
    base = base_number(r, path, document, spec_source)
    r.only(["values", "range", "relative", "n"])
    given = [k for k in ("values", "range", "relative") if r.has(k)]
    if len(given) != 1:
        raise r.error("values", f"expected exactly one of values, range, relative; got "
                      f"{', '.join(given) or 'none'}")
    if given[0] == "values":
        if r.has("n"):
            raise r.error("n", "n goes with range or relative, not with values")
        values = _numbers(r, "values")
        if not values:
            raise r.error("values", "expected at least one value, got []")
        return GridAxis(path, base, tuple(values))
    lo, hi = _pair(r, given[0])
    n = r.integer("n", minimum=1, maximum=MAX_RUNS)
    points = np.linspace(lo, hi, n) if n > 1 else np.array([lo])
    if given[0] == "relative":
        points = base * (1.0 + points)
    return GridAxis(path, base, tuple(float(v) for v in points))


def read_distributions(parameters: TableReader, document: dict[str, Any], spec_source: str
                       ) -> tuple[Distribution, ...]:
    """Every ``[parameters."path"]`` of a Monte Carlo set."""
    return tuple(read_distribution(parameter_reader(parameters, p), p, document, spec_source)
                 for p in parameters.table)


def read_distribution(r: TableReader, path: str, document: dict[str, Any], spec_source: str
                      ) -> Distribution:
    """A Monte Carlo parameter.

    ``distribution = "uniform"`` with ``range = [lo, hi]`` or ``relative = [lo, hi]`` (base *
    (1 + x)); ``distribution = "normal"`` with ``std`` or ``relative_std`` (of the base) and an
    optional ``mean`` (default: the spec's value).
    """
    base = base_number(r, path, document, spec_source)
    kind = r.choice("distribution", DISTRIBUTIONS)
    if kind == "uniform":
        r.only(["distribution", "range", "relative"])
        given = [k for k in ("range", "relative") if r.has(k)]
        if len(given) != 1:
            raise r.error("range", f"a uniform distribution takes exactly one of range, "
                          f"relative; got {', '.join(given) or 'none'}")
        lo, hi = _pair(r, given[0])
        if given[0] == "relative":
            lo, hi = sorted((base * (1.0 + lo), base * (1.0 + hi)))
        return Distribution(path, base, kind, lo, hi)
    r.only(["distribution", "mean", "std", "relative_std"])
    given = [k for k in ("std", "relative_std") if r.has(k)]
    if len(given) != 1:
        raise r.error("std", f"a normal distribution takes exactly one of std, relative_std; "
                      f"got {', '.join(given) or 'none'}")
    mean = r.number("mean", default=float(base))
    spread = r.number(given[0], minimum=0.0)
    std = spread if given[0] == "std" else spread * abs(float(base))
    return Distribution(path, base, kind, mean, std)


def _numbers(r: TableReader, key: str) -> list[Number]:
    values = r.value(key, list)
    if not all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
               for v in values):
        raise r.error(key, f"expected a list of finite numbers, got {values!r}")
    return values


def _pair(r: TableReader, key: str) -> tuple[float, float]:
    values = _numbers(r, key)
    if len(values) != 2 or values[0] > values[1]:
        raise r.error(key, f"expected [low, high] with low <= high, got {values!r}")
    return float(values[0]), float(values[1])
