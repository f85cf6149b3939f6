"""glibc's heap policy (``mallopt``), without numpy: the CLI sets it before anything large is
allocated (:func:`layered3d.cli.limit_heap_growth`), streamed runs tighten it
(:func:`optimize.memory.return_freed_memory`)."""

from __future__ import annotations

#: ``mallopt`` parameter of glibc's mmap threshold (``M_MMAP_THRESHOLD`` in ``malloc.h``).
_M_MMAP_THRESHOLD = -3
#: ``mallopt`` parameter of glibc's trim threshold (``M_TRIM_THRESHOLD``).
_M_TRIM_THRESHOLD = -1


def set_heap_policy(mmap_threshold: int, trim_threshold: int) -> bool:
    """Set glibc's heap policy for the rest of the process: blocks of ``mmap_threshold`` bytes
    or more are mapped on their own and go back to the system when freed (a fixed threshold:
    glibc stops raising it itself; at most 32 MiB), and the heap returns its free memory
    beyond ``trim_threshold`` bytes. ``False`` where ``mallopt`` is not available (not glibc)
    or refused a value."""
    import ctypes

    try:
        mallopt = ctypes.CDLL(None).mallopt
    except (OSError, AttributeError):
        return False
    trimmed = mallopt(ctypes.c_int(_M_TRIM_THRESHOLD), ctypes.c_int(int(trim_threshold)))
    mapped = mallopt(ctypes.c_int(_M_MMAP_THRESHOLD), ctypes.c_int(int(mmap_threshold)))
    return bool(trimmed) and bool(mapped)
