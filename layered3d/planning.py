"""The plan printed before every solve (and by ``layered3d plan``), and the tile executors.

The CLI chooses where tiles run: in-process, a process pool (``--workers N``) or a
dask.distributed cluster (``--scheduler tcp://HOST:PORT``, or ``local[:N]``: a cluster of N
worker processes started for the run); the library only sees an object with ``submit``.
"""

from __future__ import annotations

import argparse
import contextlib
import os
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING

from fab.profile import PrinterProfile
from layered3d.errors import UsageError, UserError
from layered3d.spec import TilingSpec
from optimize.atomic import write_json
from optimize.choices import DEFAULT_VIEW_SAMPLES
from optimize.display import Display
from optimize.formats.stats import dark_capture_warning
from optimize.lightfield import LightField
from optimize.memory import available_memory
from optimize.streamed import AnyLightField, iter_views, rebind

if TYPE_CHECKING:  # the planner, the pipeline and the depth estimate load numba: imported in
    # build_plan, so that a command's --help (add_plan_options) does not wait for them
    from layered3d.pipeline import SolveSettings
    from optimize.depth import DepthRange
    from optimize.plan import Plan

#: Views larger than this (px per side) are block-averaged before the depth estimate
#: (:func:`optimize.depth.estimate_depth_range`'s ``max_size``).
DEPTH_SIZE = 160


def add_plan_options(p: argparse.ArgumentParser) -> None:
    """Options that shape the plan: memory budget, tiles, workers, cluster."""
    g = p.add_argument_group("plan and tiling")
    g.add_argument("--memory-budget", type=float, metavar="MB",
                   help="memory the solve may use (default: half of the available memory); "
                        "over it the layers are tiled")
    g.add_argument("--tile", type=int, metavar="PX", help="force square tiles of PX layer pixels")
    g.add_argument("--overlap", type=float, default=0.5, metavar="F",
                   help="tile overlap as a fraction of the tile (default 0.5)")
    g.add_argument("--workers", type=int, default=1, metavar="N",
                   help="solve N tiles at once in worker processes (default 1: in-process)")
    g.add_argument("--scheduler", metavar="tcp://HOST:PORT|local[:N]",
                   help="solve tiles on this dask.distributed scheduler's workers; local[:N]: "
                        "on a local dask cluster of N worker processes (default --workers, "
                        "at least 2)")


def build_plan(lf: AnyLightField, display: Display, settings: SolveSettings, tiling: TilingSpec,
               printer: PrinterProfile | None = None, *, baseline_auto: bool = False,
               analyse: bool = False, view_samples: int = DEFAULT_VIEW_SAMPLES,
               ) -> tuple[Plan, AnyLightField, DepthRange | None, dict | None]:
    """Estimate depth if asked (``baseline_auto``: ``--baseline auto``; ``analyse``: always,
    as ``layered3d plan`` does), then plan with the memory budget and tiles of ``tiling``.

    Returns the plan, the light field with the planned geometry, the depth range and the
    baseline suggestion (both ``None`` when depth was not estimated). A light field streamed
    from disk is never read whole: the depth is estimated on views area-averaged to the size
    the estimate works at, the dark-capture check reads one view at a time.
    """
    from layered3d.pipeline import plan_for
    from optimize.depth import estimate_depth_range, scale_baseline, suggest_baseline
    from optimize.plan import has_parallax

    depth = suggestion = None
    scale, reason = 1.0, "as given (--baseline auto fits the scene into the depth of field)"
    if baseline_auto or analyse:
        if has_parallax(lf.geometry, lf.views):
            depth = estimate_depth_range(
                (lf if isinstance(lf, LightField) else lf.downsampled(DEPTH_SIZE)).data,
                lf.geometry, display, max_size=DEPTH_SIZE)
            sugg = suggest_baseline(depth, lf.geometry, display, lf.resolution)
            suggestion = sugg.to_dict()
            if baseline_auto:
                scale, reason = sugg.scale, sugg.reason
            else:
                reason = f"as given; --baseline auto would scale it ×{sugg.scale:.3g}: {sugg.reason}"
        elif baseline_auto:
            raise UserError("--baseline auto needs views with parallax (two or more views, "
                            "a non-zero baseline or field of view)")
    if scale != 1.0:
        lf = rebind(lf, scale_baseline(lf.geometry, scale, lf.views))
    budget = None if tiling.memory_budget_mb is None else int(tiling.memory_budget_mb * 2**20)
    try:
        plan = plan_for(lf, display, settings, memory_budget=budget,
                        workers=tiling.workers, tile_px=tiling.tile_px, overlap=tiling.overlap,
                        printer=printer, baseline_scale=scale, baseline_reason=reason,
                        view_samples=view_samples)
    except ValueError as exc:  # the options were checked: the problem does not fit the plan
        raise UserError(str(exc)) from None
    dark = dark_capture_warning(iter_views(lf), display.min_transmission)
    if dark is not None:
        plan.warnings.append(dark)
    return plan, lf, depth, suggestion


#: A light field stored in files is streamed (read a window at a time, never whole) when its
#: float32 size exceeds this fraction of the memory budget: in memory it would leave too little
#: of the budget for the solve (whose untiled form holds about twice the light field).
STREAM_FRACTION = 0.25


def stream_threshold(tiling: TilingSpec) -> int:
    """Bytes over which :func:`layered3d.options.open_input` streams the light field:
    :data:`STREAM_FRACTION` of the memory budget (``--memory-budget``, default half of the
    available memory, as the plan takes it)."""
    budget = (tiling.memory_budget_mb * 2**20 if tiling.memory_budget_mb is not None
              else available_memory() // 2)
    return int(budget * STREAM_FRACTION)


def plan_text(plan: Plan) -> str:
    """The plan as lines for the terminal."""
    d = plan.to_dict()
    lines = [f"plan: {d['rays']:,} rays, {d['unknowns']:,} unknowns, {plan.channels_solved} of "
             f"{plan.channels} channel(s) solved; estimated peak {d['estimated_peak_mb']:.0f} MB "
             f"(budget {d['memory_budget_mb']:.0f} MB), ~{d['estimated_seconds']:.1f} s"]
    for dec in plan.decisions:
        lines.append(f"  {dec.name}: {dec.choice} — {dec.reason}")
    lines += [f"warning: {w}" for w in plan.warnings]
    return "\n".join(lines)


def write_plan(out: str | os.PathLike, plan: Plan, extra: dict | None = None) -> Path:
    """Write ``out/plan.json`` (the plan plus ``extra``); returns the path."""
    path = Path(out) / "plan.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    write_json(path, {**plan.to_dict(), **(extra or {})})
    return path


def local_workers(scheduler: str, workers: int = 1) -> int | None:
    """Worker processes of ``--scheduler local[:N]`` (``local``: ``workers``, at least 2), or
    ``None`` for a scheduler's address. Raises :class:`UsageError` on ``local:`` without a
    positive count."""
    if scheduler != "local" and not scheduler.startswith("local:"):
        return None
    count = scheduler.partition(":")[2]
    if not count:
        return max(2, workers)
    if not count.isdigit() or int(count) < 1:
        raise UsageError(f"--scheduler {scheduler}: local:N needs a worker count N >= 1")
    return int(count)


@contextlib.contextmanager
def tile_executor(workers: int, scheduler: str | None) -> Iterator[tuple[object | None, int]]:
    """Yield ``(executor, tiles in flight)``: ``None`` (in-process), a process pool, or dask
    (a scheduler's address, or ``local[:N]``: a ``LocalCluster`` of N single-threaded worker
    processes started here and closed after)."""
    if scheduler is not None:
        try:
            from distributed import Client, LocalCluster
        except ImportError:
            raise UserError("--scheduler needs dask.distributed: pip install 'dask[distributed]'") from None
        from optimize.tiling import limit_worker_threads

        local = local_workers(scheduler, workers)
        cluster = None
        if local is not None:
            cluster = LocalCluster(n_workers=local, threads_per_worker=1, processes=True,
                                   dashboard_address=None)
            client = Client(cluster)
            # numba's thread count, not its configured count: the kernels' chunks (and so
            # the sums' order) stay those of this process, and the results identical
            client.run(limit_worker_threads, max(1, (os.cpu_count() or 1) // local))
        else:
            try:
                client = Client(scheduler, timeout=5)
            except OSError as exc:
                raise UserError(f"cannot reach the dask scheduler {scheduler}: {exc}") from None
        try:
            n = max(1, sum(w.get("nthreads", 1) for w in client.scheduler_info()["workers"].values()))
            yield client.get_executor(pure=False), n
        finally:
            client.close()
            if cluster is not None:
                cluster.close()
        return
    if workers <= 1:
        yield None, 1
        return
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    from optimize.tiling import limit_worker_threads

    threads = max(1, (os.cpu_count() or 1) // workers)
    with ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("spawn"),
                             initializer=limit_worker_threads, initargs=(threads,)) as pool:
        yield pool, workers
