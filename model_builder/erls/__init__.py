"""The in-house ERLS finite-element model of the flexible four-bar (eqs. (1)-(23) of [Trevisani 2003]).

Split by idea: :mod:`~model_builder.erls.mesh` (DOF numbering, element matrices, gauges, the
declaration of the compiled layout), :mod:`~model_builder.erls.element` (one element in global
axes), :mod:`~model_builder.erls.residual` (eq. (23), written once: its residual element by
element and the iteration matrices), :mod:`~model_builder.erls.kernels` (the assembled
matrices, eq. (23) in matrix form from the residual, the sensors),
:mod:`~model_builder.erls.statics` (static equilibrium, linearisation, modes, energies),
:mod:`~model_builder.erls.packed`, :mod:`~model_builder.erls.stepper`,
:mod:`~model_builder.erls.linalg` and :mod:`~model_builder.erls.integrator` (the compiled time
step), :mod:`~model_builder.erls.plant` (the :class:`ErlsPlant`).
"""

from model_builder.erls.mesh import ErlsModel, build_erls, pack_state, split_state
from model_builder.erls.plant import ErlsPlant
from model_builder.erls.statics import (StaticState, energies, linearized, measure, modes,
                                        static_at_q, static_equilibrium, stiffness_ratio,
                                        system_matrices)

__all__ = ["ErlsModel", "ErlsPlant", "StaticState", "build_erls", "energies", "linearized",
           "measure", "modes", "pack_state", "split_state", "static_at_q", "static_equilibrium",
           "stiffness_ratio", "system_matrices"]
