"""Kernel set-up events: the projectors tell listeners when numba kernels are compiled or
loaded from its cache (:func:`optimize.projectors.base.warm_up_once`), so that the CLI can say
"compiling kernels, first run only" while it happens. No numba import here: the CLI registers
a listener before anything is compiled."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass


@dataclass(frozen=True)
class KernelSetUp:
    """What :data:`KERNEL_LISTENERS` hear about a kernel set-up (:func:`warm_up_once`).

    Attributes
    ----------
    kind
        The kernels set up, named for people (``"separable"``, ``"exact"``, ``"rowwise"``).
    dtype
        Their floating-point type.
    cached
        ``True`` if numba's cache holds the compiled kernel for the current source (a load of
        under a second), ``False`` if it is compiled now (first run: seconds to tens of
        seconds), ``None`` if it could not tell.
    seconds
        ``None`` when the set-up starts; its duration when it has ended.
    operation
        Which of the kernels' operations (``"forward projection"``, ``"fused pass"``, …):
        each is compiled on its first use, so a solve compiles only what it runs.
    """

    kind: str
    dtype: str
    cached: bool | None
    seconds: float | None = None
    operation: str = ""


#: Callbacks told when kernels are set up, before (``seconds is None``) and after: the CLI
#: says "compiling kernels, first run only" and how long it took. Libraries never print.
KERNEL_LISTENERS: list[Callable[[KernelSetUp], None]] = []
