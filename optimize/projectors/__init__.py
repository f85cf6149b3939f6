"""The propagation matrix ``P`` as a linear operator, in four implementations with one
interface (:class:`Projector`), and the factories that choose among them.

========================  =================================================================
module                    contents
========================  =================================================================
:mod:`.base`              :class:`Projector`, :class:`PassResult`, :class:`TransmittancePass`,
                          :func:`log_target`, :func:`layout_column_sums`, warm-up helpers
:mod:`.separable`         :class:`MatrixFreeProjector`: per-axis tables (air, paraxial)
:mod:`.rowwise`           :class:`RowwiseProjector`: light fields whose rows do not couple
:mod:`.exact`             :class:`ExactProjector`: exact (Snell) crossings of a stack
:mod:`.explicit`          :class:`ExplicitProjector`, :func:`build_sparse_matrix`
:mod:`.factory`           :func:`make_projector`, :func:`projector_for_layout`,
                          :func:`resolve_refraction`
:mod:`.kernels`           the compiled (numba) kernels behind the matrix-free projectors
========================  =================================================================
"""

from optimize.projectors.base import (
    LayoutShapes,
    PassResult,
    Projector,
    TransmittancePass,
    layout_column_sums,
    log_target,
)
from optimize.projectors.exact import ExactProjector
from optimize.projectors.explicit import ExplicitProjector, build_sparse_matrix
from optimize.projectors.factory import (
    DEFAULT_REFRACTION,
    PROJECTOR_KINDS,
    REFRACTION_MODELS,
    make_projector,
    projector_for_layout,
    resolve_refraction,
)
from optimize.projectors.rowwise import RowwiseProjector, decoupled_rows, transposed_layout
from optimize.projectors.separable import MatrixFreeProjector

__all__ = [
    "DEFAULT_REFRACTION",
    "PROJECTOR_KINDS",
    "REFRACTION_MODELS",
    "ExactProjector",
    "ExplicitProjector",
    "LayoutShapes",
    "MatrixFreeProjector",
    "PassResult",
    "Projector",
    "RowwiseProjector",
    "TransmittancePass",
    "build_sparse_matrix",
    "decoupled_rows",
    "layout_column_sums",
    "log_target",
    "make_projector",
    "projector_for_layout",
    "resolve_refraction",
    "transposed_layout",
]
