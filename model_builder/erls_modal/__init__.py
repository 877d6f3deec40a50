"""The modal ERLS twin: eq. (23) of [Trevisani 2003] on a few elastic coordinates per pose.

Split by idea: :mod:`~model_builder.erls_modal.basis` (the pose grid and the basis: modes and
static shapes, slow and fast), :mod:`~model_builder.erls_modal.reduction` (eq. (23) projected:
the coefficient tables), :mod:`~model_builder.erls_modal.kernels` (compiled: the reduced
equations, the Runge-Kutta step, the sensors), :mod:`~model_builder.erls_modal.statics`
(equilibrium, linearisation), :mod:`~model_builder.erls_modal.model` (the built twin of a spec
and its modes), :mod:`~model_builder.erls_modal.plant` (the :class:`ModalErlsPlant`).  The
derivation is in ``docs/architecture.md``, "The modal ERLS twin".
"""

from model_builder.erls_modal.model import ModalModel, build_modal, modal_modes
from model_builder.erls_modal.plant import ModalErlsPlant

__all__ = ["ModalErlsPlant", "ModalModel", "build_modal", "modal_modes"]
