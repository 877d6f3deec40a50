"""The ERLS-vs-Exudyn validation campaign (``twin validate``): what is compared, on which meshes.

The ERLS model (the paper's formulation, :mod:`model_builder.erls`) is checked against the
independent Exudyn model (:mod:`model_builder.exudyn_system`) of the same spec:

* linearised modes at alpha = 0, 22.5, 45 deg, crank free and locked: ERLS on the paper's mesh
  and on a converged mesh, Exudyn, and Table 2 of [Trevisani 2003];
* static holding torques of both engines and the rigid kinetostatic torque;
* open loop from the static equilibrium at alpha = 0: holding torque plus a 0.3 N m step at
  t = 0.1 s, 0.6 s of ticks of T through the Plant protocol (:func:`twin.loop.experiments.open_loop`);
  NRMSE of ERLS against Exudyn;
* mesh convergence of the first three frequencies of both engines;
* the mass-proportional Rayleigh term, which Exudyn's elements lack, measured on the ERLS model.

:mod:`validation.report` turns a :class:`Validation` into tables, plots and files; its
:meth:`Validation.verdict` says which acceptance checks passed.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, replace

from model_builder.erls import ErlsPlant
from model_builder.errors import TwinError
from model_builder.exudyn_model import REFERENCE_STEP_S as EXUDYN_STEP_S
from model_builder.exudyn_model import ExudynPlant
from twin.loop.configuration import Configuration
from twin.loop.experiments import OpenLoopRun, Stop, TorqueStep, open_loop, warm_up
from validation.engine_modes import (PAPER_MESH, ConvergencePoint, HoldingTorque,
                                     ModeComparison, compare_modes, holding_torques,
                                     max_mode_rel_diff, mesh_convergence)
from validation.engine_response import MassDampingEffect, mass_damping_effect, nrmse
from validation.paper import (ALPHA_NRMSE_TOLERANCE, GAUGE_NRMSE_TOLERANCE, MODE_TOLERANCE,
                              TABLE2_EXPERIMENTAL_HZ, TABLE2_NUMERICAL_HZ)


@dataclass(frozen=True)
class OpenLoopCase:
    """The open-loop experiment: torque = holding + ``step.torque_nm`` from ``step.step_time_s``."""

    alpha0_rad: float = 0.0
    step: TorqueStep = TorqueStep(0.3, 0.1)
    duration_s: float = 0.6


@dataclass(frozen=True)
class ValidationConfig:
    """Meshes and step sizes of one validation run.

    ``erls_mesh`` is the converged ERLS mesh the engines are compared on; the open loop runs
    both engines at step sizes at which their own responses are converged, and once more with
    the ERLS production settings (``spec.erls_mesh``, its default step) for information.
    """

    erls_paper_mesh: tuple[int, int, int]
    erls_mesh: tuple[int, int, int]
    exudyn_mesh: tuple[int, int, int]
    erls_step_s: float
    exudyn_step_s: float
    angles_deg: tuple[float, ...]
    convergence_meshes: tuple[tuple[int, int, int], ...]
    quick: bool
    open_loop: OpenLoopCase = OpenLoopCase()

    @property
    def label(self) -> str:
        """How the meshes of this configuration are called in reports."""
        return "quick: coarse meshes, not converged" if self.quick else "converged meshes"


def full_config(configuration: Configuration) -> ValidationConfig:
    """The reference run: converged meshes and steps."""
    return ValidationConfig(PAPER_MESH, (12, 16, 16), configuration.linkage.exudyn_mesh,
                            1.25e-4, EXUDYN_STEP_S, (0.0, 22.5, 45.0),
                            ((1, 2, 2), (2, 3, 3), (3, 4, 5), (4, 6, 6), (6, 8, 9), (8, 11, 13),
                             (12, 16, 18), (24, 32, 36)), quick=False)


def quick_config(configuration: Configuration) -> ValidationConfig:
    """Coarse meshes and steps for the default test suite (a few seconds)."""
    return ValidationConfig(PAPER_MESH, (4, 6, 6), (3, 4, 5), 2.5e-4, 2.5e-4, (0.0, 22.5, 45.0),
                            ((1, 2, 2), (2, 3, 3), (4, 6, 6)), quick=True)


@dataclass(frozen=True, eq=False)
class Validation:
    """One complete ERLS-vs-Exudyn validation (see the module docstring).

    ``runs`` holds the open-loop runs by label: ``"erls"``, ``"exudyn"`` (the comparison),
    ``"erls defaults"`` (the production mesh and step) and ``"erls without beta"``.
    """

    configuration: Configuration
    config: ValidationConfig
    modes: list[ModeComparison]
    holding: list[HoldingTorque]
    runs: dict[str, OpenLoopRun]
    mass_damping: MassDampingEffect
    convergence: list[ConvergencePoint]
    wall_time_s: float

    @property
    def spec(self):
        return self.configuration.linkage

    @property
    def open_loop_nrmse(self) -> dict[str, float]:
        return nrmse(self.runs["erls"], self.runs["exudyn"])

    @property
    def default_open_loop_nrmse(self) -> dict[str, float]:
        return nrmse(self.runs["erls defaults"], self.runs["exudyn"])

    def verdict(self) -> dict[str, dict]:
        """Each acceptance check: the measured value, its tolerance and whether it passed."""
        err = self.open_loop_nrmse
        checks = {"modes_max_rel_diff": (max_mode_rel_diff(self.modes), MODE_TOLERANCE),
                  "open_loop_alpha_nrmse": (err["alpha"], ALPHA_NRMSE_TOLERANCE),
                  "open_loop_c1_nrmse": (err["C1"], GAUGE_NRMSE_TOLERANCE),
                  "open_loop_c3_nrmse": (err["C3"], GAUGE_NRMSE_TOLERANCE)}
        return {name: {"value": value, "tolerance": tol, "passed": bool(value <= tol)}
                for name, (value, tol) in checks.items()}

    @property
    def passed(self) -> bool:
        return all(c["passed"] for c in self.verdict().values())

    def summary_json(self) -> dict:
        """The ``twin validate --json`` object."""
        return {"max_mode_rel_diff": max_mode_rel_diff(self.modes),
                "open_loop_nrmse": self.open_loop_nrmse,
                "meshes": self.config.label,
                "verdict": self.verdict(), "passed": self.passed,
                "modes": [r.as_json() for r in self.modes],
                "paper_table2": {"numerical_hz": dict(TABLE2_NUMERICAL_HZ),
                                 "experimental_hz": dict(TABLE2_EXPERIMENTAL_HZ)}}

    def as_json(self) -> dict:
        """Everything, for ``validation.json``."""
        c = self.config
        runs = {label: {"engine": r.engine, "wall_time_s": r.wall_time_s,
                        "wall_per_simulated_s": r.wall_time_s / r.t_end_s,
                        "n_steps": r.n_steps, "holding_torque_nm": r.holding_torque_nm}
                for label, r in self.runs.items()}
        return {**self.summary_json(),
                "config": {"quick": c.quick, "erls_paper_mesh": list(c.erls_paper_mesh),
                           "erls_mesh": list(c.erls_mesh), "exudyn_mesh": list(c.exudyn_mesh),
                           "erls_step_s": c.erls_step_s, "exudyn_step_s": c.exudyn_step_s,
                           "erls_default_mesh": list(self.spec.erls_mesh),
                           "open_loop": {"alpha0_rad": c.open_loop.alpha0_rad,
                                         "step_time_s": c.open_loop.step.step_time_s,
                                         "step_torque_nm": c.open_loop.step.torque_nm,
                                         "duration_s": c.open_loop.duration_s,
                                         "tick_s": self.configuration.sampling_time_s}},
                "open_loop_nrmse_erls_defaults": self.default_open_loop_nrmse,
                "runs": runs,
                "holding_torques": [h.as_json() for h in self.holding],
                "mass_proportional_damping": self.mass_damping.as_json(),
                "mesh_convergence": [p.as_json() for p in self.convergence],
                "wall_time_s": self.wall_time_s}


class Interrupted(Exception):
    """The campaign was stopped by its ``stop()`` (nothing of it is reported)."""


class ValidationRunError(TwinError):
    """An open-loop run of the campaign failed (the message says which and why)."""


def validate(configuration: Configuration, quick: bool = False,
             progress: Callable[[str], None] | None = None, stop: Stop = lambda: False
             ) -> Validation:
    """Run the whole comparison (``quick``: coarse meshes and steps, for the test suite).

    Raises
    ------
    Interrupted
        If ``stop()`` returned true between two stages or during an open-loop run.
    TwinError
        If a run failed (the message says which).
    """
    say = progress or (lambda _message: None)
    spec = configuration.linkage
    config = quick_config(configuration) if quick else full_config(configuration)
    warm_up(configuration)
    t0 = time.perf_counter()
    stages = 6

    def stage(k: int, text: str) -> None:
        if stop():
            raise Interrupted(text)
        say(f"[{k}/{stages}] {text}")

    stage(1, f"modes at {', '.join(f'{a:g}' for a in config.angles_deg)} deg, crank free "
             f"and locked")
    modes = compare_modes(spec, config.angles_deg, config.erls_paper_mesh, config.erls_mesh,
                          config.exudyn_mesh)
    stage(2, "holding torques")
    holding = holding_torques(spec, config.angles_deg, config.erls_mesh, config.exudyn_mesh)
    stage(3, f"open loop: ERLS mesh {config.erls_mesh}, Exudyn mesh {config.exudyn_mesh}")
    case, tick = config.open_loop, configuration.sampling_time_s
    plants = {"erls": ErlsPlant(spec, config.erls_mesh, max_step_s=config.erls_step_s),
              "exudyn": ExudynPlant(spec, config.exudyn_mesh, max_step_s=config.exudyn_step_s),
              "erls defaults": ErlsPlant(spec),
              "erls without beta": ErlsPlant(replace(spec, rayleigh_mass_1_per_s=0.0),
                                             config.erls_mesh, max_step_s=config.erls_step_s)}
    runs = {}
    for label, plant in plants.items():
        run = open_loop(plant, case.step, case.duration_s, tick, alpha0_rad=case.alpha0_rad,
                        stop=stop)
        if run.status == "interrupted":
            raise Interrupted(f"open loop {label}")
        if run.status == "failed":
            raise ValidationRunError(f"open loop {label}: {run.message}")
        runs[label] = run
    stage(4, "mass-proportional damping on the ERLS")
    beta = mass_damping_effect(spec, config.erls_mesh, config.exudyn_mesh, case.alpha0_rad,
                               runs["erls"], runs["erls without beta"])
    stage(5, f"mesh convergence on {len(config.convergence_meshes)} meshes")
    convergence = mesh_convergence(spec, config.convergence_meshes)
    stage(6, "done")
    return Validation(configuration, config, modes, holding, runs, beta, convergence,
                      time.perf_counter() - t0)
