"""Memory checks made *before* large allocations, so that an impossible size is a clear error
naming what needed the memory, never a traceback from deep inside numpy."""

from __future__ import annotations

import math
import os

import numpy as np


class MemoryBudgetError(ValueError):
    """An allocation would exceed the memory available (the message names what and how much)."""


def _proc_kib(path: str, key: str) -> int | None:
    """The ``key:`` line of a ``/proc`` file in bytes (its value is in KiB), or ``None``."""
    try:
        with open(path, encoding="ascii") as f:
            for line in f:
                if line.startswith(key + ":"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    return None


def available_memory() -> int:
    """Bytes of memory available to new allocations (``MemAvailable``, else free pages)."""
    found = _proc_kib("/proc/meminfo", "MemAvailable")
    if found is not None:
        return found
    return int(os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE"))


def _size(nbytes: float) -> str:
    for unit, scale in (("GiB", 2**30), ("MiB", 2**20), ("KiB", 2**10)):
        if nbytes >= scale:
            return f"{nbytes / scale:.3g} {unit}"
    return f"{nbytes:.0f} bytes"


def array_bytes(shape: tuple[int, ...], dtype: type | np.dtype = np.float32) -> int:
    """Bytes of an array of ``shape`` and ``dtype`` (exact integer, no overflow)."""
    return math.prod(int(n) for n in shape) * np.dtype(dtype).itemsize


def require_memory(nbytes: float, what: str, hint: str = "",
                   available: int | None = None) -> None:
    """Raise :class:`MemoryBudgetError` if ``nbytes`` exceed the memory available.

    Parameters
    ----------
    nbytes
        Bytes the caller is about to allocate (all of its arrays together).
    what
        What needs them, e.g. ``"the light field (3×3 views × 100000×100000 px)"``.
    hint
        What to change, appended to the message.
    available
        Bytes available (default :func:`available_memory`).
    """
    free = available_memory() if available is None else available
    if nbytes > free:
        raise MemoryBudgetError(f"{what} needs {_size(nbytes)}, more than the {_size(free)} of "
                                f"memory available{'; ' + hint if hint else ''}")


def require_array(shape: tuple[int, ...], dtype: type | np.dtype, what: str, hint: str = "",
                  count: int = 1) -> None:
    """:func:`require_memory` for ``count`` arrays of ``shape`` and ``dtype``."""
    require_memory(count * array_bytes(shape, dtype), what, hint)


def resident_memory() -> int:
    """Bytes this process holds resident now (``VmRSS``; 0 where the system does not say)."""
    return _proc_kib("/proc/self/status", "VmRSS") or 0


def return_freed_memory(threshold: int = 2**20) -> bool:
    """Make glibc's ``malloc`` give blocks of ``threshold`` bytes or more back to the system
    as soon as they are freed (a fixed mmap threshold), for the rest of the process.

    By default glibc raises its threshold (up to 32 MiB) after the first large blocks are
    freed and then keeps freed arrays of that size in its heap: a long run's resident memory
    creeps up by its largest temporaries (measured: +80 MB over a streamed run of
    9×9 × 480² views, ``tests/app/test_bigdata.py``). The heap's own free memory goes back
    from 128 KiB (glibc's default trim threshold; the CLI's run policy keeps more). Returns
    ``False`` where ``mallopt`` is not available (not glibc); costs a page fault per page of
    each new large array.
    """
    from optimize.heap import set_heap_policy

    return set_heap_policy(threshold, 128 * 1024)
