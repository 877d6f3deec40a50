"""Pick an engine by name: the one place that knows which plants and modal solvers exist.

The names are cheap to import (a command line's parser shows them): the engines themselves are
imported only when one is built.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from model_builder.errors import ArgumentError

if TYPE_CHECKING:
    from model_builder.modal import ModalResult
    from model_builder.plant import Plant
    from model_builder.spec import LinkageSpec

ENGINES = ("erls", "erls-modal", "exudyn")
OBSERVER_MODELS = ("erls", "erls-modal")
"""The engines a lockstep twin can run on (a compiled tick the observer steps)."""
CRANK_CASES = ("free", "locked")
"""The crank's condition in a modal analysis: ``free`` (motor torque held constant) or
``locked``."""


def _check(engine: str) -> None:
    if engine not in ENGINES:
        raise ArgumentError("engine", f"expected one of {', '.join(ENGINES)}, got {engine!r}")


def make_plant(engine: str, spec: LinkageSpec, mesh: tuple[int, int, int] | None = None
               ) -> Plant:
    """A fresh plant of ``engine`` for ``spec``; ``mesh`` overrides that engine's spec mesh."""
    _check(engine)
    if engine == "erls":
        from model_builder.erls import ErlsPlant
        return ErlsPlant(spec, mesh)
    if engine == "erls-modal":
        from model_builder.erls_modal import ModalErlsPlant
        return ModalErlsPlant(spec, mesh, n_modes=spec.erls_modal_modes)
    from model_builder.exudyn_model import ExudynPlant
    return ExudynPlant(spec, mesh)


def compute_modes(engine: str, spec: LinkageSpec, alpha_rad: float, crank: str = "free",
                  mesh: tuple[int, int, int] | None = None) -> ModalResult:
    """Linearised modes of ``engine`` about the static equilibrium at ``alpha_rad``."""
    _check(engine)
    if engine == "erls":
        from model_builder.erls import build_erls, modes
        return modes(build_erls(spec, mesh), alpha_rad, crank)
    if engine == "erls-modal":
        from model_builder.erls_modal import build_modal, modal_modes
        return modal_modes(build_modal(spec, mesh, spec.erls_modal_modes), alpha_rad, crank)
    from model_builder.exudyn_model import exudyn_modes
    return exudyn_modes(spec, alpha_rad, crank, mesh)


def default_mesh(engine: str, spec: LinkageSpec) -> tuple[int, int, int]:
    """The mesh ``engine`` uses for ``spec`` when none is given (the modal ERLS twin is reduced
    from the ERLS on its mesh)."""
    _check(engine)
    return spec.exudyn_mesh if engine == "exudyn" else spec.erls_mesh
