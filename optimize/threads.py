"""How many threads a compiled kernel runs with: from its work and from the cores free now.

numba runs every ``prange`` region on its thread pool (the OpenMP layer here). Two things
made that slow (issue 17, measured on a 2-core machine):

* **Small work.** A parallel region costs a wake-up of every pool thread; a pass over a small
  light field (5×5 views × 128², a few ms) is split into about twenty regions, and splitting
  them across threads cost more than it saved. Below :data:`MIN_WORK_PER_THREAD` ray–layer
  crossings per thread a pass runs on fewer threads, down to one.
* **Busy machines.** With other processes on the cores, a pool thread that waits for a
  descheduled peer spins, burning the time the peer needs (a 0.3 s solve took up to 15 s
  beside two CPU-bound processes). The package sets OpenMP's passive wait policy (unless the
  environment already sets one, :func:`configure_wait_policy`), and a pass uses no more
  threads than the cores left free by the other processes (:func:`free_cores`, from the load
  average less this process's own recent use).

The thread count changes only how the work is scheduled, never the result: the kernels split
their work into chunks fixed when the projector is built (from the configured thread count,
``numba.config.NUMBA_NUM_THREADS``), and each chunk's sums are added in the same order
whatever thread ran it.

``LAYERED3D_THREADS`` fixes the count (an integer) or restores numba's default (``all``).
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Iterator
from contextlib import contextmanager

#: Ray–layer crossings a pass gives each thread at least (below that, fewer threads): measured
#: with ``bench/bench_threads.py --sweep`` (2-core AMD EPYC, 2026-12-21, load 1.7–2.5): passes
#: of 0.05–0.2 M crossings ran 0.72–0.95× as fast on two threads as on one; from 0.5 M
#: crossings two threads won mostly (0.95–2.5×), from 2 M always (1.5–1.8×).
MIN_WORK_PER_THREAD = 200_000

#: Seconds a free-core estimate is reused (the load average moves slowly; reading it is cheap
#: but not free).
FREE_CORES_TTL_S = 1.0

_free: tuple[float, int] | None = None  # (monotonic time, free cores)
# (monotonic time, process CPU seconds) at the last look; the first look measures from import,
# so a process that has been busy loading its input does not count itself as another's load
_usage: tuple[float, float] | None = (time.monotonic(), time.process_time())


def configure_wait_policy() -> None:
    """Set ``OMP_WAIT_POLICY=PASSIVE`` unless the environment sets a wait policy: idle pool
    threads sleep instead of spinning, so a busy machine's other processes keep their cores
    (must run before numba starts its OpenMP pool; :mod:`optimize` runs it on import)."""
    if "OMP_WAIT_POLICY" not in os.environ and "GOMP_SPINCOUNT" not in os.environ:
        os.environ["OMP_WAIT_POLICY"] = "PASSIVE"


def usable_cores() -> int:
    """Cores this process may run on (its CPU affinity), at least 1."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return max(1, os.cpu_count() or 1)


def free_cores(now: float | None = None) -> int:
    """Cores not taken by other processes: usable cores less the 1-minute load average, less
    this process's own share of it (its CPU use since the last look, in cores), at least 1.
    Reused for :data:`FREE_CORES_TTL_S`."""
    global _free, _usage
    t = time.monotonic() if now is None else now
    if _free is not None and t - _free[0] < FREE_CORES_TTL_S:
        return _free[1]
    cores = usable_cores()
    try:
        load = os.getloadavg()[0]
    except (AttributeError, OSError):
        return cores
    cpu = time.process_time()
    own = 0.0
    if _usage is not None and t > _usage[0]:
        own = max(0.0, (cpu - _usage[1]) / (t - _usage[0]))
    _usage = (t, cpu)
    others = max(0.0, load - own)
    # a core counts as taken once others use three quarters of it: the 1-minute average
    # trails what has ended, and with passive waiting a thread too many costs little
    free = max(1, min(cores, cores - math.floor(others + 0.25)))
    _free = (t, free)
    return free


def configured_threads() -> int:
    """The thread count the package may use at most: ``LAYERED3D_THREADS`` if it is an
    integer, else numba's (``NUMBA_NUM_THREADS``, default the machine's cores)."""
    import numba

    cap = int(numba.config.NUMBA_NUM_THREADS)  # type: ignore[attr-defined]  # set via globals()
    value = os.environ.get("LAYERED3D_THREADS", "").strip().lower()
    if value.isdigit() and int(value) > 0:
        return min(cap, int(value))
    return cap


def kernel_threads(work: int) -> int:
    """Threads for a pass of ``work`` ray–layer crossings: no more than the work fills at
    :data:`MIN_WORK_PER_THREAD` each, than :func:`free_cores` and than the caller's own
    numba thread count (``numba.set_num_threads`` of the calling thread: a tile worker or a
    paused solve keeps its cap); all of the caller's with ``LAYERED3D_THREADS`` set."""
    import numba

    mine = int(numba.get_num_threads())
    if os.environ.get("LAYERED3D_THREADS", "").strip():
        return min(mine, configured_threads())
    return max(1, min(mine, work // MIN_WORK_PER_THREAD, free_cores()))


@contextmanager
def threads_for(work: int) -> Iterator[int]:
    """Run the block (a kernel call) with :func:`kernel_threads` of ``work``; the calling
    thread's count is restored afterwards."""
    import numba

    previous = int(numba.get_num_threads())
    count = kernel_threads(work)
    if count == previous:
        yield count
        return
    numba.set_num_threads(count)
    try:
        yield count
    finally:
        numba.set_num_threads(previous)
