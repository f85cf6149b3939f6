"""The propagation matrix ``P`` as a linear operator: the interface and what every
implementation shares.

``P`` maps the absorbance of every layer pixel (``alpha``, shape ``(N, H, W, C)``) to the
log-domain attenuation of every ray (shape ``(U, V, S, T, C)``): the displayed light field is
``exp(−P alpha)``. Channels share one ``P``. The implementations (:mod:`optimize.projectors`):

* :class:`~optimize.projectors.separable.MatrixFreeProjector` (default) computes ``P x`` and
  ``Pᵀ y`` from the per-axis tables with compiled kernels and stores no matrix;
  :class:`~optimize.projectors.rowwise.RowwiseProjector` does so row by row where the rows of a
  light field do not couple;
* :class:`~optimize.projectors.exact.ExactProjector` traces the exact (Snell) crossings of a
  refracting stack;
* :class:`~optimize.projectors.explicit.ExplicitProjector` builds ``P`` as a ``scipy.sparse``
  CSR matrix (small problems, verification, export).

All implement :class:`Projector`; solvers only see that interface.
"""

from __future__ import annotations

import time
from abc import ABC, abstractmethod
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, replace
from functools import partial
from typing import TYPE_CHECKING, ClassVar, Protocol

import numpy as np

from optimize.display import Display
from optimize.jit_events import KERNEL_LISTENERS, KernelSetUp
from optimize.lightfield import Geometry, select_views
from optimize.projectors.kernels.fused import SART, TRANSMITTANCE, absent, pass_constants
from optimize.rays import AxisTables, RayLayout, ray_layout
from optimize.threads import threads_for

if TYPE_CHECKING:  # scipy is imported where it is used (a solve needs none)
    import scipy.sparse as sp
    from scipy.sparse.linalg import LinearOperator


@dataclass(frozen=True)
class PassResult:
    """Outcome of one residual back projection (see :meth:`Projector.residual_backprojection`).

    Attributes
    ----------
    backprojection
        ``Pᵀ R (target − P alpha)``, shape ``(N, H, W, C)``.
    squared_error
        ``Σ (exp(−P alpha) − linear)²`` over all rays and channels (float64).
    weighted_residual
        ``Σ (target − P alpha)² / r`` over rays with row sum ``r > 0`` (float64).
    """

    backprojection: np.ndarray
    squared_error: float
    weighted_residual: float


@dataclass(frozen=True)
class TransmittancePass:
    """Outcome of one transmittance-domain pass (see :meth:`Projector.transmittance_backprojection`).

    Attributes
    ----------
    backprojection
        ``Pᵀ [w ⊙ (e − linear) ⊙ e]`` with ``e = exp(−P alpha)``, shape ``(N, H, W, C)``: minus
        the gradient of ``½ Σ w (e − linear)²``.
    squared_error
        ``Σ (e − linear)²`` over all rays and channels (float64, unweighted).
    curvature
        ``Pᵀ [w ⊙ e² ⊙ r]`` (``r`` the row sums), the diagonal majorizer of the Gauss–Newton
        matrix ``Pᵀ W E² P``, shape ``(N, H, W, C)``; ``None`` unless asked for.
    """

    backprojection: np.ndarray
    squared_error: float
    curvature: np.ndarray | None = None


class Scratch:
    """Named scratch arrays of a projector and its kernels, each reused while its shape stays
    the same (one per name)."""

    def __init__(self, dtype: np.dtype) -> None:
        self.dtype = dtype
        self._arrays: dict[str, np.ndarray] = {}

    def get(self, name: str, shape: tuple[int, ...], dtype: np.dtype | None = None) -> np.ndarray:
        """Scratch array ``name`` of ``shape`` (of ``dtype``, default the projector's)."""
        buf = self._arrays.get(name)
        if buf is None or buf.shape != shape:
            buf = self._arrays[name] = np.empty(shape, dtype=dtype or self.dtype)
        return buf

    def bits(self, shape: tuple[int, ...]) -> np.ndarray:
        """Integer scratch of the float's size (``exp_neg``'s and ``log_target``'s)."""
        return self.get("bits", shape, bits_dtype(self.dtype))


def bits_dtype(dtype: np.dtype) -> np.dtype:
    """The integer type of ``dtype``'s size (``int32`` for float32, ``int64`` for float64)."""
    return np.dtype(np.int32 if dtype == np.float32 else np.int64)


class LayoutShapes:
    """The shapes of an operator over ``self.layout`` (a :class:`~optimize.rays.RayLayout`)."""

    layout: RayLayout

    @property
    def layer_shape(self) -> tuple[int, int, int]:
        """``(N, H, W)``."""
        d = self.layout.display
        return d.layers, d.rows, d.cols

    @property
    def ray_shape(self) -> tuple[int, int, int, int]:
        """``(U, V, S, T)``."""
        return (*self.layout.views, *self.layout.resolution)


#: The compiled operations of a :class:`FusedProjector`, each compiled on first use (or
#: loaded from numba's cache), with its name for people.
OPERATIONS = {"forward": "forward projection", "adjoint": "back projection",
              "fused": "fused pass", "row_sums": "row sums", "emit": "emitted light"}


class Projector(LayoutShapes, ABC):
    """Interface of the propagation matrix; see the module docstring."""

    def __init__(self, layout: RayLayout, dtype: type | np.dtype = np.float32) -> None:
        self.layout = layout
        self.dtype = np.dtype(dtype)
        if self.dtype not in (np.float32, np.float64):
            raise ValueError(f"dtype must be float32 or float64, got {self.dtype}")
        self._row_sums: np.ndarray | None = None
        self._column_sums: np.ndarray | None = None
        self._scratch = Scratch(self.dtype)
        #: Ray model: ``"air"`` (no refracting stack), ``"paraxial"`` (each slab an air gap of
        #: ``d / n``: the per-axis tables) or ``"exact"`` (Snell's law per ray).
        self.model = "paraxial" if layout.display.refracting else "air"

    # ------------------------------------------------------------------ shapes
    @property
    def display(self) -> Display:
        """The display whose layers are the unknowns."""
        return self.layout.display

    @property
    def shape(self) -> tuple[int, int]:
        """``(rays, unknowns)`` per channel."""
        return self.layout.n_rays, self.layout.display.unknowns

    # ------------------------------------------------------------------ checks
    def _check_layers(self, alpha: np.ndarray) -> np.ndarray:
        a = np.asarray(alpha)
        if a.ndim != 4 or a.shape[:3] != self.layer_shape:
            raise ValueError(f"layer array must have shape {(*self.layer_shape, 'C')}, got {a.shape}")
        return np.ascontiguousarray(a, dtype=self.dtype)

    def _check_rays(self, rays: np.ndarray, name: str = "ray array") -> np.ndarray:
        r = np.asarray(rays)
        if r.ndim != 5 or r.shape[:4] != self.ray_shape:
            raise ValueError(f"{name} must have shape {(*self.ray_shape, 'C')}, got {r.shape}")
        return np.ascontiguousarray(r, dtype=self.dtype)

    def _check_pass(self, alpha: np.ndarray, target: np.ndarray | None,
                    linear: np.ndarray) -> tuple[np.ndarray, np.ndarray | None, np.ndarray]:
        """Checked ``(alpha, target, linear)`` of a fused pass: shapes, one channel count
        (``target`` may be ``None``)."""
        a = self._check_layers(alpha)
        t = None if target is None else self._check_rays(target, "target")
        lin = self._check_rays(linear, "light field")
        chans = a.shape[3]
        if (t is not None and t.shape[4] != chans) or lin.shape[4] != chans:
            raise ValueError("alpha, target and light field must have the same channels")
        return a, t, lin

    # ------------------------------------------------------------------ operator
    @abstractmethod
    def forward(self, alpha: np.ndarray) -> np.ndarray:
        """``P alpha``: ``(N, H, W, C)`` → ``(U, V, S, T, C)``."""

    @abstractmethod
    def adjoint(self, rays: np.ndarray) -> np.ndarray:
        """``Pᵀ rays``: ``(U, V, S, T, C)`` → ``(N, H, W, C)``."""

    def row_sums(self) -> np.ndarray:
        """Sum of ``P``'s entries per ray, ``(U, V, S, T)``: the number of layers it crosses."""
        if self._row_sums is None:
            rows, cols = self.layout.rows, self.layout.cols
            ay = (rows.w0 + rows.w1).astype(self.dtype)  # (U, N, S)
            ax = (cols.w0 + cols.w1).astype(self.dtype)  # (V, N, T)
            self._row_sums = np.einsum("ins,jnt->ijst", ay, ax, optimize=True).astype(self.dtype)
        return self._row_sums

    def restrict_views(self, view_rows: np.ndarray | None,
                       view_cols: np.ndarray | None) -> Projector:
        """The rows of ``P`` that belong to the views ``view_rows × view_cols`` (``None``: all),
        as a projector of the same kind built from the sliced per-axis tables."""
        layout = self.layout
        rows, cols = layout.rows, layout.cols
        views = list(layout.views)
        if view_rows is not None:
            rows = rows.select(np.asarray(view_rows, dtype=np.intp))
            views[0] = len(view_rows)
        if view_cols is not None:
            cols = cols.select(np.asarray(view_cols, dtype=np.intp))
            views[1] = len(view_cols)
        return type(self)(replace(layout, views=(views[0], views[1]), rows=rows, cols=cols),
                          self.dtype)

    def missed_rays(self) -> int:
        """Rays that cross no layer (row sum 0), counted one view row at a time (no full array).

        Blurring the layers (``P K``) keeps them: a blur of positive weights reaches wherever
        ``P`` does.
        """
        rows, cols = self.layout.rows, self.layout.cols
        ax = cols.w0 + cols.w1  # (V, N, T)
        missed = 0
        for i in range(rows.w0.shape[0]):
            hits = np.einsum("ns,jnt->jst", rows.w0[i] + rows.w1[i], ax, optimize=True)
            missed += int(np.count_nonzero(hits == 0))
        return missed

    def column_sums(self) -> np.ndarray:
        """Sum of ``P``'s entries per layer pixel, ``(N, H, W)``; 0 where no ray reaches."""
        if self._column_sums is None:
            self._column_sums = layout_column_sums(self.layout).astype(self.dtype)
        return self._column_sums

    def residual_backprojection(self, alpha: np.ndarray, target: np.ndarray | None,
                                linear: np.ndarray) -> PassResult:
        """One SART pass: ``Pᵀ R (target − P alpha)`` plus error sums (see :class:`PassResult`).

        ``target`` is the log-domain target (absorbance per ray), ``linear`` the light field
        the displayed ``exp(−P alpha)`` is compared with. ``target=None`` derives it from
        ``linear``, as :func:`log_target` does (the matrix-free projector does so ray by ray
        without storing it).
        """
        if target is None:
            target = log_target(np.asarray(linear), self.row_sums(), self.display.max_absorbance)
        q = self.forward(alpha)
        rs = self.row_sums()[..., None].astype(np.float64)
        sq = float(np.sum((np.exp(-q.astype(np.float64)) - linear) ** 2))
        d = target.astype(np.float64) - q
        hit = rs > 0
        safe = np.where(hit, rs, 1.0)
        weighted = np.where(hit, d / safe, 0.0)
        wres = float(np.sum(np.where(hit, d * d / safe, 0.0)))
        return PassResult(self.adjoint(weighted.astype(self.dtype)), sq, wres)

    def transmittance_backprojection(self, alpha: np.ndarray, linear: np.ndarray, *,
                                     weighted: bool = False,
                                     curvature: bool = False) -> TransmittancePass:
        """One transmittance-domain pass: ``Pᵀ [w ⊙ (e − linear) ⊙ e]``, ``e = exp(−P alpha)``,
        and the squared error (see :class:`TransmittancePass`).

        ``weighted`` sets the per-ray weight ``w = 1/r`` (``r`` the row sum, as SART weights;
        0 for rays that cross no layer), else ``w = 1``. ``curvature`` also returns the
        Gauss–Newton diagonal majorizer ``Pᵀ [w ⊙ e² ⊙ r]`` (one more back projection). This
        generic version runs a forward and one or two adjoint projections with two ray-sized
        arrays in the projector's dtype; the matrix-free projectors fuse them into one pass.
        """
        a, _, lin = self._check_pass(alpha, None, linear)
        e = self.forward(a)  # q = P alpha, turned into e = exp(−q) in place
        np.negative(e, out=e)
        np.exp(e, out=e)
        d = np.subtract(e, lin, out=np.empty_like(e))  # e − L: the only other ray-sized array
        sq = 0.0
        for i in range(d.shape[0]):  # Σ (e − L)² accumulated in float64, one view row at a time
            row = d[i].reshape(-1).astype(np.float64)
            sq += float(np.dot(row, row))
        rs = self.row_sums()[..., None]
        w = np.divide(1.0, rs, out=np.zeros_like(rs), where=rs > 0) if weighted else None
        if w is not None:
            d *= w
        d *= e
        back = self.adjoint(d)
        curv = None
        if curvature:
            np.multiply(e, e, out=e)
            e *= (rs * w) if w is not None else rs
            curv = self.adjoint(e)
        return TransmittancePass(back, sq, curv)

    def emitted(self, alpha: np.ndarray) -> np.ndarray:
        """The light field this model says the layers show: ``exp(−P alpha)``, ``(U, V, S, T, C)``
        in the projector's dtype (models with several rays per view pixel average them)."""
        q = self.forward(alpha)
        np.negative(q, out=q)
        np.exp(q, out=q)
        return q

    def add_emitted(self, alpha: np.ndarray, acc: np.ndarray) -> None:
        """``acc += exp(−P alpha)`` (``acc`` shaped like :meth:`emitted`'s result, in the
        projector's dtype): the running sum of several sub-pixel points' light fields
        (:mod:`optimize.as_printed`). The separable matrix-free projector adds in its kernel,
        with no ray-sized temporary."""
        acc += self.emitted(alpha)

    def prepare(self, operations: Iterable[str] = ("forward", "adjoint", "fused")) -> None:
        """Compile whatever ``operations`` (``"forward"``, ``"adjoint"``, ``"fused"``,
        ``"row_sums"``) need before they are timed; nothing to do here (numpy and scipy),
        the matrix-free projectors compile their kernels (:meth:`FusedProjector.prepare`)."""

    def sparse_matrix(self) -> sp.csr_matrix | None:
        """``P`` as a CSR matrix (rays × layer pixels, one channel) where the projector's model
        has one cheaply (the explicit matrix, or the same rays' matrix for a matrix-free
        projector), else ``None`` (ink spread, several rays per pixel: use
        :meth:`as_linear_operator`). Solvers that apply ``P`` many thousand times on small
        problems (``lsq``) take it."""
        return None

    def as_linear_operator(self) -> LinearOperator:
        """Single-channel ``P`` as a ``scipy.sparse.linalg.LinearOperator`` (vectors in, out)."""
        from scipy.sparse.linalg import LinearOperator

        n_rays, n_unknowns = self.shape
        layer_shape = (*self.layer_shape, 1)
        ray_shape = (*self.ray_shape, 1)

        def matvec(x: np.ndarray) -> np.ndarray:
            return self.forward(np.reshape(x, layer_shape)).ravel()

        def rmatvec(y: np.ndarray) -> np.ndarray:
            return self.adjoint(np.reshape(y, ray_shape)).ravel()

        return LinearOperator((n_rays, n_unknowns), matvec=matvec, rmatvec=rmatvec,
                              dtype=self.dtype)


class Kernels(Protocol):
    """The compiled kernels behind a :class:`FusedProjector`, holding their tables and using
    its :class:`Scratch`."""

    #: Rows of partial sums the fused pass writes (one per chunk or per image row).
    stat_rows: int
    #: The kernels' name for people (``"separable"``, ``"exact"``, ``"rowwise"``).
    name: str
    #: Per operation of :data:`OPERATIONS`, its top-level numba functions (their cache tells a
    #: compile from a load).
    dispatchers: ClassVar[dict[str, tuple]]

    def forward(self, alpha: np.ndarray, out: np.ndarray) -> None:
        """``out = P alpha`` (checked, contiguous arrays of the projector's dtype)."""

    def adjoint(self, rays: np.ndarray, out: np.ndarray) -> None:
        """``out = Pᵀ rays``."""

    def fused_pass(self, kind: int, weighted: bool, alpha: np.ndarray, target: np.ndarray,
                   linear: np.ndarray, consts: tuple, out: np.ndarray, curv: np.ndarray,
                   stats: np.ndarray) -> None:
        """The fused pass of ``kind`` (``SART`` or ``TRANSMITTANCE`` of
        :mod:`optimize.projectors.kernels.fused`) into ``out`` (and ``curv``), its partial
        sums into the :attr:`stat_rows` rows of ``stats``; ``target`` and ``curv`` may be
        empty (:func:`~optimize.projectors.kernels.fused.absent`: derive the target, no
        curvature)."""


class FusedProjector(Projector):
    """A matrix-free projector whose operations run compiled :class:`Kernels` — its two fused
    passes, :meth:`residual_backprojection` and :meth:`transmittance_backprojection`, one
    kernel each in one pass over the rays (no ray-sized array). Subclasses set ``_kernels``."""

    _kernels: Kernels

    def __init__(self, layout: RayLayout, dtype: type | np.dtype = np.float32) -> None:
        super().__init__(layout, dtype)
        #: Constants of the kernels' row body (:func:`~optimize.projectors.kernels.fused.pass_constants`).
        self._consts = pass_constants(self.dtype, layout.display.max_absorbance)

    @abstractmethod
    def _tiny(self) -> FusedProjector:
        """A projector of a tiny problem with the same kernels and argument types (what
        :meth:`prepare` compiles on)."""

    def prepare(self, operations: Iterable[str] = tuple(OPERATIONS)) -> None:
        """Compile (or load from numba's cache) the kernels of ``operations`` now, each once
        per process and dtype, on a tiny problem, telling :data:`KERNEL_LISTENERS` (the CLI
        says "compiling …"). Each operation also does this on its first call; solvers call
        it for the operations they use before their clock starts, so compilation never lands
        in a timed iteration and a solve compiles only what it uses."""
        kernels = self._kernels
        for operation in operations:
            if operation == "row_sums":
                continue  # numpy from the tables; the exact projector has its own
            self._compile_companions(operation)
            warm_up_once(kernels.name, self.dtype, operation,
                         kernels.dispatchers.get(operation, ()), partial(self._exercise, operation))

    def _compile_companions(self, operation: str) -> None:
        """Where ``operation`` is about to compile (not in numba's cache), start child
        processes compiling the operations a run needs after it (the kernels'
        ``companions``), so that a first run compiles them on another core
        (:mod:`optimize.projectors.precompile`)."""
        kernels = self._kernels
        later = getattr(kernels, "companions", {}).get(operation, ())
        if not later or (kernels.name, self.dtype, operation) in _WARMED:
            return
        if kernels_cached(kernels.dispatchers.get(operation, ()), self.dtype) is not False:
            return
        from optimize.projectors import precompile

        for other in later:
            if ((kernels.name, self.dtype, other) not in _WARMED and
                    kernels_cached(kernels.dispatchers.get(other, ()), self.dtype) is False):
                precompile.start(kernels.name, self.dtype, other)

    def _exercise(self, operation: str) -> None:
        exercise(self._tiny(), operation)

    def forward(self, alpha: np.ndarray) -> np.ndarray:
        a = self._check_layers(alpha)
        self.prepare(("forward",))
        out = np.empty((*self.ray_shape, a.shape[3]), dtype=self.dtype)
        with threads_for(self._work(a.shape[3])):
            self._kernels.forward(a, out)
        return out

    def emitted(self, alpha: np.ndarray) -> np.ndarray:
        if "emit" not in self._kernels.dispatchers:
            return super().emitted(alpha)
        a = self._check_layers(alpha)
        out = np.zeros((*self.ray_shape, a.shape[3]), dtype=self.dtype)
        self._emit(a, out)
        return out

    def add_emitted(self, alpha: np.ndarray, acc: np.ndarray) -> None:
        if "emit" not in self._kernels.dispatchers:
            super().add_emitted(alpha, acc)
            return
        a = self._check_layers(alpha)
        shape = (*self.ray_shape, a.shape[3])
        if acc.shape != shape or acc.dtype != self.dtype or not acc.flags.c_contiguous:
            raise ValueError(f"the sum of emitted light fields must be a contiguous {shape} "
                             f"{self.dtype} array, got {acc.shape} {acc.dtype}")
        self._emit(a, acc)

    def _emit(self, alpha: np.ndarray, out: np.ndarray) -> None:
        self.prepare(("emit",))
        with threads_for(self._work(alpha.shape[3])):
            self._kernels.emit(alpha, out)  # type: ignore[attr-defined]

    def adjoint(self, rays: np.ndarray) -> np.ndarray:
        r = self._check_rays(rays)
        self.prepare(("adjoint",))
        out = np.empty((*self.layer_shape, r.shape[4]), dtype=self.dtype)
        with threads_for(self._work(r.shape[4])):
            self._kernels.adjoint(r, out)
        return out

    def _work(self, channels: int) -> int:
        """Ray–layer crossings of one pass over ``channels`` (what sets its threads,
        :func:`optimize.threads.kernel_threads`)."""
        return self.layout.n_rays * self.layout.display.layers * channels

    def _fused_pass(self, kind: int, weighted: bool, alpha: np.ndarray, target: np.ndarray | None,
                    linear: np.ndarray, curvature: bool, columns: int) -> tuple:
        """Run the fused pass of ``kind``: ``(out, curv or None, stats)``, ``stats`` with
        ``columns`` partial sums per row."""
        self.prepare(("fused",))
        out = np.empty((*self.layer_shape, alpha.shape[3]), dtype=self.dtype)
        curv = np.empty_like(out) if curvature else absent(self.dtype, 4)
        stats = np.zeros((self._kernels.stat_rows, columns), dtype=np.float64)
        with threads_for(self._work(alpha.shape[3])):
            self._kernels.fused_pass(kind, weighted, alpha,
                                     absent(self.dtype, 5) if target is None else target, linear,
                                     self._consts, out, curv, stats)
        return out, (curv if curvature else None), stats

    def residual_backprojection(self, alpha: np.ndarray, target: np.ndarray | None,
                                linear: np.ndarray) -> PassResult:
        a, t, lin = self._check_pass(alpha, target, linear)
        out, _curv, stats = self._fused_pass(SART, False, a, t, lin, False, 2)
        return PassResult(out, float(stats[:, 0].sum()), float(stats[:, 1].sum()))

    def transmittance_backprojection(self, alpha: np.ndarray, linear: np.ndarray, *,
                                     weighted: bool = False,
                                     curvature: bool = False) -> TransmittancePass:
        a, _, lin = self._check_pass(alpha, None, linear)
        out, curv, stats = self._fused_pass(TRANSMITTANCE, bool(weighted), a, None, lin,
                                            curvature, 1)
        return TransmittancePass(out, float(stats[:, 0].sum()), curv)


def log_target(linear: np.ndarray, row_sums: np.ndarray, max_absorbance: float) -> np.ndarray:
    """The log-domain target of every ray: ``min(−log L, r · amax)``.

    A ray crossing ``r`` layers can show no less than ``t_min^r``; exact zeros in ``L`` map to
    that bound (finite). Computed one view row at a time, returned in ``linear``'s dtype.
    """
    out = np.empty(linear.shape, dtype=linear.dtype)
    tiny = np.finfo(linear.dtype).tiny
    for i in range(linear.shape[0]):
        np.minimum(-np.log(np.maximum(linear[i], tiny)), row_sums[i][..., None] * max_absorbance,
                   out=out[i])
    return out


def layout_column_sums(layout: RayLayout) -> np.ndarray:
    """Column sums of the separable ``P`` of ``layout``, ``(N, H, W)`` float64, from its
    per-axis tables alone (no projector, no kernels); 0 where no ray reaches."""
    d = layout.display
    per_row = _axis_column_sums(layout.rows, d.rows)  # (N, H)
    per_col = _axis_column_sums(layout.cols, d.cols)  # (N, W)
    return per_row[:, :, None] * per_col[:, None, :]


def _axis_column_sums(tables: AxisTables, count: int) -> np.ndarray:
    """Per layer, the total weight each pixel index receives from all views and pixels: ``(N, count)``."""
    _views, n_layers, _pixels = tables.w0.shape
    out = np.zeros((n_layers, count), dtype=np.float64)
    for n in range(n_layers):
        np.add.at(out[n], tables.i0[:, n].ravel(), tables.w0[:, n].ravel())
        np.add.at(out[n], tables.i1[:, n].ravel(), tables.w1[:, n].ravel())
    return out




def restricted(geometry: Geometry, layout: RayLayout, view_rows: np.ndarray | None,
               view_cols: np.ndarray | None) -> tuple[Geometry, tuple[int, int], RayLayout]:
    """``geometry`` and ``layout`` restricted to the views ``view_rows × view_cols`` (``None``:
    all): the restricted geometry, its view counts and its layout."""
    u_count, v_count = layout.views
    rows = list(range(u_count)) if view_rows is None else [int(i) for i in view_rows]
    cols = list(range(v_count)) if view_cols is None else [int(j) for j in view_cols]
    sub = select_views(geometry, rows, cols, layout.views)
    views = (len(rows), len(cols))
    return sub, views, ray_layout(sub, layout.display, views, layout.resolution,
                                  layout.interpolation)


# ---------------------------------------------------------------------------- warm-up

_WARMED: set[tuple[str, np.dtype, str]] = set()


def warm_up_once(kind: str, dtype: type | np.dtype, operation: str,
                 dispatchers: Sequence[object], run: Callable[[], object]) -> None:
    """Call ``run`` — which compiles (or loads from numba's cache) ``operation`` of the ``kind``
    kernels for ``dtype`` — once per process per ``(kind, dtype, operation)``, telling
    :data:`KERNEL_LISTENERS` before and after (``dispatchers``: the operation's top-level
    numba functions, whose cache says whether this is a compile or a load)."""
    key = (kind, np.dtype(dtype), operation)
    if key in _WARMED:
        return
    _WARMED.add(key)
    event = KernelSetUp(kind, key[1].name,
                        kernels_cached(dispatchers, key[1]) if KERNEL_LISTENERS else None,
                        operation=OPERATIONS.get(operation, operation))
    for listener in KERNEL_LISTENERS:
        listener(event)
    start = time.perf_counter()
    from optimize.projectors import precompile

    precompile.wait(kind, key[1], operation)  # a child compiling it: then a load from the cache
    run()
    done = replace(event, seconds=time.perf_counter() - start)
    for listener in KERNEL_LISTENERS:
        listener(done)


def kernels_cached(dispatchers: Sequence[object], dtype: type | np.dtype = np.float32
                   ) -> bool | None:
    """Whether numba's on-disk cache holds every one of ``dispatchers`` (numba functions with
    ``cache=True``) compiled for ``dtype`` from the current source: its index file exists, is
    not stale (numba's index records the source's time stamp; a changed source reads as
    empty) and holds a signature with ``dtype``. ``None`` if numba's cache cannot be
    inspected."""
    import os

    name = np.dtype(dtype).name
    try:
        for dispatcher in dispatchers:
            files = dispatcher._cache._cache_file  # type: ignore[attr-defined]
            if not os.path.exists(files._index_path):
                return False
            if not any(name in str(key) for key in files._load_index()):
                return False
        return True
    except (AttributeError, KeyError, OSError, ValueError, TypeError, EOFError):
        return None


def exercise(proj: Projector, operation: str) -> None:
    """Run ``operation`` of ``proj`` (:data:`OPERATIONS`) in every mode it has, for 1 and 3
    channels: compiles its kernels (one signature per dtype; the modes share it)."""
    for chans in (1, 3):
        alpha = np.full((*proj.layer_shape, chans), 0.1, dtype=proj.dtype)
        rays = np.full((*proj.ray_shape, chans), 0.5, dtype=proj.dtype)
        if operation == "forward":
            proj.forward(alpha)
        elif operation == "adjoint":
            proj.adjoint(rays)
        elif operation == "fused":
            proj.residual_backprojection(alpha, rays, rays)
            proj.residual_backprojection(alpha, None, rays)
            for weighted in (False, True):
                proj.transmittance_backprojection(alpha, rays, weighted=weighted)
                proj.transmittance_backprojection(alpha, rays, weighted=weighted, curvature=True)
        elif operation == "row_sums":
            proj.row_sums()
        elif operation == "emit":
            proj.add_emitted(alpha, np.zeros((*proj.ray_shape, chans), dtype=proj.dtype))
        else:
            raise ValueError(f"unknown projector operation {operation!r}; one of "
                             f"{', '.join(OPERATIONS)}")
