"""Compile kernels in a process of their own while this one compiles others.

numba compiles one function at a time per process (a global compiler lock), and a first run
on a machine compiles the kernels a run needs one after the other: the separable fused pass
(about 12 s on a quiet 2-core machine) and then the emitted light of the views as printed
(about 2 s). Started when the fused pass begins to compile on a cold cache, a child process
compiles the emitted light on the other core into numba's on-disk cache; when this process
needs it, it waits for the child and loads it from the cache (:func:`wait`). Nothing starts
where the cache already holds the kernel, and a child that fails only means this process
compiles the kernel itself.

The child is :mod:`optimize.projectors.compile_worker`; only the separable kernels
(``KIND`` ``separable``) compile there. This module imports no kernels.
"""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np

#: Child processes compiling ``(kind, dtype name, operation)``.
_RUNNING: dict[tuple[str, str, str], subprocess.Popen] = {}
#: Kinds whose kernels a child can compile (:mod:`optimize.projectors.compile_worker`).
KINDS = ("separable",)


def start(kind: str, dtype: type | np.dtype, operation: str) -> bool:
    """Start a child process compiling ``operation`` of the ``kind`` kernels for ``dtype``
    (unless one runs already or ``kind`` is not in :data:`KINDS`); ``True`` if one runs now.
    The child inherits the environment (numba's cache folder, thread settings)."""
    key = (kind, np.dtype(dtype).name, operation)
    if kind not in KINDS:
        return False
    if key in _RUNNING:
        return True
    # the child imports this package from where this process did
    root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    path = os.pathsep.join(p for p in (root, os.environ.get("PYTHONPATH", "")) if p)
    try:
        _RUNNING[key] = subprocess.Popen(
            [sys.executable, "-m", "optimize.projectors.compile_worker", *key],
            stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
            env={**os.environ, "PYTHONPATH": path})
    except OSError:
        return False
    return True


def wait(kind: str, dtype: type | np.dtype, operation: str) -> bool | None:
    """Wait for the child compiling ``operation`` (if one was started): ``True`` if it
    compiled, ``False`` if it failed (the caller compiles), ``None`` if none was started."""
    proc = _RUNNING.pop((kind, np.dtype(dtype).name, operation), None)
    if proc is None:
        return None
    return proc.wait() == 0
