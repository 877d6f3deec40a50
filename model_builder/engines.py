"""Pick an engine by name: the one place that knows which plants and modal solvers exist."""

from __future__ import annotations

from model_builder.modal import ModalResult
from model_builder.plant import Plant
from model_builder.spec import LinkageSpec

ENGINES = ("erls", "exudyn")


def make_plant(engine: str, spec: LinkageSpec, mesh: tuple[int, int, int] | None = None
               ) -> Plant:
    """A fresh plant of ``engine`` for ``spec``; ``mesh`` overrides that engine's spec mesh."""
    if engine == "erls":
        from model_builder.erls_plant import ErlsPlant
        return ErlsPlant(spec, mesh)
    if engine == "exudyn":
        from model_builder.exudyn_model import ExudynPlant
        return ExudynPlant(spec, mesh)
    raise ValueError(f"unknown engine {engine!r}, expected one of {ENGINES}")


def compute_modes(engine: str, spec: LinkageSpec, alpha_rad: float, crank: str = "free",
                  mesh: tuple[int, int, int] | None = None) -> ModalResult:
    """Linearised modes of ``engine`` about the static equilibrium at ``alpha_rad``."""
    if engine == "erls":
        from model_builder.erls import build_erls, modes
        return modes(build_erls(spec, mesh), alpha_rad, crank)
    if engine == "exudyn":
        from model_builder.exudyn_model import exudyn_modes
        return exudyn_modes(spec, alpha_rad, crank, mesh)
    raise ValueError(f"unknown engine {engine!r}, expected one of {ENGINES}")
