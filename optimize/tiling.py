"""Tiling the layer plane (thesis 5.6): overlapping tiles, each its own small problem, blended.

A tile is a window of layer pixels (the same on every layer) plus only the rays that reach
it. For fronto-parallel layers a ray's row crossing depends on (view row, layer, image row)
and its column crossing on (view column, layer, image column), so the rays that stay inside a
tile's rows on every layer form, per view row, a run of image rows (and likewise for columns):
the tile is a problem of the same kind, with its own per-axis tables sliced out of the full
display's (:func:`axis_window`) and a window of every view (plus the parallax margin) read
through a window reader (:mod:`optimize.windows`). A ray that leaves the tile on some layer is
left out of that tile (its value is explained by pixels outside it); tiles overlap so that
every layer pixel is well constrained in some tile, and the solved absorbance is blended with
quadratic masks, normalised by their sum.

Tiles run in-process, or on any ``concurrent.futures.Executor``-like object (``submit`` →
future with ``result()``): a process pool, or a dask.distributed client's executor.
"""

from __future__ import annotations

import logging
import math
import os
import socket
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np

from optimize.display import Display
from optimize.problem import prepare_problem
from optimize.projectors import projector_for_layout
from optimize.rays import AxisTables, RayLayout
from optimize.solvers.base import SolveResult, StopRules
from optimize.windows import WindowReader

log = logging.getLogger(__name__)

#: ``solver(problem, *, rules, relaxation, initial, callback) -> SolveResult`` (e.g. ``sart``).
Solver = Callable[..., SolveResult]


def tile_count(resolution: int, tile: int, overlap: int) -> int:
    """Eq. 5.1: ``⌈(R − o) / (r − o)⌉`` tiles of ``r`` pixels overlapping by ``o`` cover ``R``."""
    if tile < 1:
        raise ValueError(f"tile size must be >= 1 pixel, got {tile}")
    if not 0 <= overlap < tile:
        raise ValueError(f"tile overlap must lie in [0, tile size {tile}), got {overlap}")
    if tile >= resolution:
        return 1
    return max(1, math.ceil((resolution - overlap) / (tile - overlap)))


@dataclass(frozen=True)
class Tile:
    """Layer pixel window ``rows[0]:rows[1]``, ``cols[0]:cols[1]`` (on every layer)."""

    index: tuple[int, int]
    rows: tuple[int, int]
    cols: tuple[int, int]


@dataclass(frozen=True)
class TileGrid:
    """Tiles of ``tile`` pixels overlapping by ``overlap`` over ``resolution`` (all vertical first).

    Tiles are laid out from the top left in steps of ``tile − overlap`` (eq. 5.1); the last
    tile of a row or column is clipped to the layer.
    """

    resolution: tuple[int, int]
    tile: tuple[int, int]
    overlap: tuple[int, int]

    def __post_init__(self) -> None:
        tile = tuple(min(int(t), int(r)) for t, r in zip(self.tile, self.resolution))
        overlap = tuple(min(int(o), t - 1) if t < r else 0
                        for o, t, r in zip(self.overlap, tile, self.resolution))
        object.__setattr__(self, "tile", tile)
        object.__setattr__(self, "overlap", overlap)
        for t, o, r in zip(tile, overlap, self.resolution):
            tile_count(r, t, o)

    @property
    def counts(self) -> tuple[int, int]:
        """``(N_y, N_x)`` by eq. 5.1."""
        return (tile_count(self.resolution[0], self.tile[0], self.overlap[0]),
                tile_count(self.resolution[1], self.tile[1], self.overlap[1]))

    def tiles(self) -> list[Tile]:
        """All tiles, row-major."""
        ny, nx = self.counts
        out = []
        for ty in range(ny):
            r0 = ty * (self.tile[0] - self.overlap[0])
            for tx in range(nx):
                c0 = tx * (self.tile[1] - self.overlap[1])
                out.append(Tile((ty, tx), (r0, min(r0 + self.tile[0], self.resolution[0])),
                                (c0, min(c0 + self.tile[1], self.resolution[1]))))
        return out

    def to_dict(self) -> dict:
        """JSON-ready description."""
        return {"tile_px": list(self.tile), "overlap_px": list(self.overlap),
                "count": list(self.counts), "tiles": self.counts[0] * self.counts[1]}


def quadratic_mask(length: int, blend: bool) -> np.ndarray:
    """Blending weights along one tile axis: ``4 t (1 − t)`` at ``t = (x + ½) / length``.

    Weights rise quadratically toward the middle and stay > 0 at the tile's edge pixels, so a
    pixel only one tile covers keeps that tile's value. ``blend=False`` gives ones.
    """
    if not blend:
        return np.ones(length, dtype=np.float32)
    t = (np.arange(length, dtype=np.float64) + 0.5) / length
    return (4.0 * t * (1.0 - t)).astype(np.float32)


@dataclass(frozen=True)
class AxisWindow:
    """The rays of one axis a tile keeps: per view, image pixels ``start[v] : start[v] + length``."""

    start: np.ndarray
    length: int
    tables: AxisTables


def axis_window(tables: AxisTables, lo: int, hi: int, image_count: int) -> AxisWindow:
    """Slice the full display's tables of one axis down to the layer pixels ``lo:hi``.

    A ray is kept if every tap it has on any layer falls inside ``lo:hi`` (taps outside the
    display have weight 0 and do not count) and it hits at least one layer. Per view the kept
    image pixels form a run; runs are padded to a common length (padding rays get weight 0, so
    the tile's solve ignores them) and indices become tile-local.
    """
    w0, w1, i0, i1 = tables.w0, tables.w1, tables.i0, tables.i1
    inside0 = (w0 == 0) | ((i0 >= lo) & (i0 < hi))
    inside1 = (w1 == 0) | ((i1 >= lo) & (i1 < hi))
    keep = np.all(inside0 & inside1, axis=1) & np.any((w0 + w1) > 0, axis=1)  # (views, pixels)
    views = keep.shape[0]
    first = np.zeros(views, dtype=np.int64)
    last = np.full(views, -1, dtype=np.int64)
    for v in range(views):
        idx = np.flatnonzero(keep[v])
        if idx.size:
            first[v], last[v] = idx[0], idx[-1]
    length = int(np.max(last - first + 1)) if views else 0
    length = max(length, 0)
    start = np.clip(np.minimum(first, image_count - length), 0, None)
    n_layers = w0.shape[1]
    shape = (views, n_layers, length)
    out_i0 = np.zeros(shape, np.int32)
    out_i1 = np.zeros(shape, np.int32)
    out_w0 = np.zeros(shape, np.float32)
    out_w1 = np.zeros(shape, np.float32)
    for v in range(views):
        if length == 0:
            break
        ks = start[v] + np.arange(length)
        k = keep[v, ks][None, :]
        out_w0[v] = np.where(k, w0[v][:, ks], 0.0)
        out_w1[v] = np.where(k, w1[v][:, ks], 0.0)
        out_i0[v] = np.where(out_w0[v] > 0, i0[v][:, ks] - lo, 0)
        out_i1[v] = np.where(out_w1[v] > 0, i1[v][:, ks] - lo, 0)
    return AxisWindow(start.astype(np.int64), length,
                      AxisTables(out_i0, out_i1, out_w0, out_w1))


def tile_display(display: Display, tile: Tile) -> Display:
    """The sub-display of ``tile``: its pixels, at the full display's pitch and depths."""
    py, px = display.pixel_pitch_mm
    rows = tile.rows[1] - tile.rows[0]
    cols = tile.cols[1] - tile.cols[0]
    return replace(display, rows=rows, cols=cols, height_mm=rows * py, width_mm=cols * px)


@dataclass(frozen=True)
class TileProblem:
    """Everything a worker needs to solve one tile (small: tables, not the light field)."""

    tile: Tile
    layout: RayLayout
    row_start: np.ndarray
    col_start: np.ndarray

    @property
    def window(self) -> tuple[slice, slice]:
        """Image rows and columns to read (union over views, with the parallax margin)."""
        s = self.layout.resolution
        return (slice(int(self.row_start.min()), int(self.row_start.max()) + s[0]),
                slice(int(self.col_start.min()), int(self.col_start.max()) + s[1]))

    def gather(self, window: np.ndarray) -> np.ndarray:
        """Per-view runs ``(U, V, S', T', C)`` out of the read ``window``."""
        rs, cs = self.window
        s_len, t_len = self.layout.resolution
        ri = (self.row_start - rs.start)[:, None] + np.arange(s_len)[None, :]  # (U, S')
        ci = (self.col_start - cs.start)[:, None] + np.arange(t_len)[None, :]  # (V, T')
        u_count, v_count = self.layout.views
        return np.ascontiguousarray(window[np.arange(u_count)[:, None, None, None],
                                           np.arange(v_count)[None, :, None, None],
                                           ri[:, None, :, None], ci[None, :, None, :]])


def tile_problem(layout: RayLayout, tile: Tile) -> TileProblem | None:
    """The tile's rays and tables, or ``None`` if no ray stays inside it."""
    disp = layout.display
    s_count, t_count = layout.resolution
    rw = axis_window(layout.rows, tile.rows[0], tile.rows[1], s_count)
    cw = axis_window(layout.cols, tile.cols[0], tile.cols[1], t_count)
    if rw.length == 0 or cw.length == 0:
        return None
    sub = RayLayout(layout.views, (rw.length, cw.length), tile_display(disp, tile),
                    layout.interpolation, rw.tables, cw.tables)
    return TileProblem(tile, sub, rw.start, cw.start)


@dataclass(frozen=True)
class TileTask:
    """A tile to solve: its problem, its data (or a reader), the solver and its settings."""

    problem: TileProblem
    data: np.ndarray | None
    reader: WindowReader | None
    solver: Solver
    rules: StopRules
    relaxation: float | None
    projector: str
    #: Layers kept as they are and the tile's crop of their absorbance ``(N, h, w, C)``
    #: (:func:`optimize.problem.prepare_problem`'s ``fixed``), or ``None``.
    fixed: tuple[tuple[int, ...], np.ndarray] | None = None


@dataclass(frozen=True)
class TileOutcome:
    """A solved tile: its absorbance ``(N, h, w, C)``, what the solve reported and where it ran
    (``worker``: host and process id)."""

    tile: Tile
    absorbance: np.ndarray
    psnr_db: float
    iterations: int
    seconds: float
    rays: int
    worker: str = ""


def solve_tile(task: TileTask) -> TileOutcome:
    """Solve one tile (runs in a worker process or on a dask worker as well as in-process)."""
    t0 = time.perf_counter()
    tp = task.problem
    data = task.data
    if data is None:
        if task.reader is None:
            raise ValueError(f"tile {tp.tile.index}: neither data nor a window reader given")
        data = tp.gather(task.reader(*tp.window))
    proj = projector_for_layout(tp.layout, task.projector)
    problem = prepare_problem(proj, data, task.fixed)
    del data
    result = task.solver(problem, rules=task.rules, relaxation=task.relaxation, initial=None,
                         callback=None)
    return TileOutcome(tp.tile, result.absorbance.astype(np.float32), result.final.psnr_db,
                       result.final.iteration, time.perf_counter() - t0, proj.layout.n_rays,
                       f"{socket.gethostname()}:{os.getpid()}")


@dataclass
class TiledResult:
    """Blended absorbance ``(N, H, W, C)`` and per-tile outcomes (without their arrays)."""

    absorbance: np.ndarray
    tiles: list[dict]
    seconds: float
    skipped: int


def solve_tiled(layout: RayLayout, reader: WindowReader, channels: int, grid: TileGrid,
                solver: Solver, *, rules: StopRules | None = None, relaxation: float | None = 1.0,
                projector: str = "matrix-free", executor=None, max_pending: int | None = None,
                send_reader: bool = False, blend: tuple[bool, bool] | None = None,
                on_tile: Callable[[int, int, TileOutcome], object] | None = None,
                fixed: tuple[tuple[int, ...], np.ndarray] | None = None) -> TiledResult:
    """Solve the problem of ``layout`` tile by tile and blend the tiles.

    Parameters
    ----------
    layout
        The full problem's rays and display (:func:`optimize.rays.ray_layout`).
    reader
        Window reader of the light field (:mod:`optimize.windows`).
    channels
        Channels the reader returns.
    grid
        Tile layout over ``(display.rows, display.cols)``.
    solver
        Any solver with the signature of :func:`optimize.solvers.sart.sart`.
    rules, relaxation, projector
        Passed to every tile's solve (``relaxation=None``: the solver's default).
    executor
        ``None``: tiles run here, one after another. Else an object with ``submit(fn, arg)``
        returning a future (``concurrent.futures`` pools, ``dask.distributed`` executors).
    max_pending
        Tiles in flight at once (bounds the memory the parent holds); default 2 per worker.
    send_reader
        Workers read their own windows (``reader`` must be picklable, e.g.
        :class:`~optimize.windows.NpyWindow`); default: the parent reads and sends the window.
    blend
        Blend along (rows, cols); default: along every axis with overlap.
    on_tile
        Called with ``(done, total, outcome)`` after each tile.
    fixed
        ``(layers, absorbance (N, rows, cols, channels))``: those layers (0-based) are kept at
        that absorbance in every tile (each tile gets its crop), the others solved; blended,
        the kept layers come out as given.
    """
    t0 = time.perf_counter()
    disp = layout.display
    if grid.resolution != (disp.rows, disp.cols):
        raise ValueError(f"tile grid covers {grid.resolution} pixels but the layers have "
                         f"{(disp.rows, disp.cols)}")
    rules = rules or StopRules()
    blend = blend or (grid.overlap[0] > 0, grid.overlap[1] > 0)
    shape = (disp.layers, disp.rows, disp.cols, channels)
    acc = np.zeros(shape, dtype=np.float32)
    weight = np.zeros((disp.rows, disp.cols), dtype=np.float32)
    tiles = grid.tiles()
    problems = [(t, tile_problem(layout, t)) for t in tiles]
    todo = [tp for _t, tp in problems if tp is not None]
    skipped = len(tiles) - len(todo)
    outcomes: list[dict] = []
    log.info("tiled solve: %d tiles of %d×%d px (%d reached by no ray), %s", len(todo),
             grid.tile[0], grid.tile[1], skipped,
             "in-process" if executor is None else type(executor).__name__)

    def task_of(tp: TileProblem) -> TileTask:
        data = None if send_reader else tp.gather(reader(*tp.window))
        held = None
        if fixed is not None:
            (r0, r1), (c0, c1) = tp.tile.rows, tp.tile.cols
            held = (fixed[0], np.ascontiguousarray(fixed[1][:, r0:r1, c0:c1]))
        return TileTask(tp, data, reader if send_reader else None, solver, rules, relaxation,
                        projector, held)

    def absorb(out: TileOutcome) -> None:
        (r0, r1), (c0, c1) = out.tile.rows, out.tile.cols
        mask = np.outer(quadratic_mask(r1 - r0, blend[0]), quadratic_mask(c1 - c0, blend[1]))
        acc[:, r0:r1, c0:c1] += mask[None, :, :, None] * out.absorbance
        weight[r0:r1, c0:c1] += mask
        outcomes.append({"index": list(out.tile.index), "rows": list(out.tile.rows),
                         "cols": list(out.tile.cols), "rays": out.rays, "psnr_db": out.psnr_db,
                         "iterations": out.iterations, "seconds": out.seconds,
                         "worker": out.worker})
        log.debug("tile %s (rows %d:%d, cols %d:%d): %.2f dB after %d iterations in %.2f s",
                  out.tile.index, r0, r1, c0, c1, out.psnr_db, out.iterations, out.seconds)
        if on_tile is not None:
            on_tile(len(outcomes), len(todo), out)

    if executor is None:
        for tp in todo:
            absorb(solve_tile(task_of(tp)))
    else:
        limit = max_pending or 2 * max(1, getattr(executor, "_max_workers", 2) or 2)
        pending: deque = deque()
        for tp in todo:
            if len(pending) >= limit:
                absorb(pending.popleft().result())
            pending.append(executor.submit(solve_tile, task_of(tp)))
        while pending:
            absorb(pending.popleft().result())
    covered = weight > 0
    np.divide(acc, weight[None, :, :, None], out=acc, where=covered[None, :, :, None])
    acc[:, ~covered] = 0.0
    if not np.isfinite(acc).all():
        raise FloatingPointError("tiled solve produced non-finite absorbance")
    return TiledResult(acc, outcomes, time.perf_counter() - t0, skipped)


def limit_worker_threads(threads: int) -> None:
    """Process-pool initializer: cap numba's threads so workers do not oversubscribe cores."""
    import numba

    available = numba.config.NUMBA_NUM_THREADS  # type: ignore[attr-defined]  # set via globals()
    numba.set_num_threads(max(1, min(int(threads), available)))
