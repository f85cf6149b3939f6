"""The child process of :mod:`optimize.projectors.precompile`: ``python -m
optimize.projectors.compile_worker KIND DTYPE OPERATION`` compiles ``OPERATION`` of the ``KIND``
kernels for ``DTYPE`` into numba's on-disk cache, on the tiny problem of
:meth:`~optimize.projectors.separable.MatrixFreeProjector.tiny` (the signatures a run uses)."""

from __future__ import annotations

import sys
from collections.abc import Sequence

import numpy as np

from optimize.projectors.precompile import KINDS


def main(argv: Sequence[str] | None = None) -> int:
    """Compile ``OPERATION`` of the ``KIND`` kernels for ``DTYPE`` (``argv``: those three;
    default the command line); returns the exit code (2: arguments it cannot compile)."""
    args = list(sys.argv[1:] if argv is None else argv)
    if len(args) != 3 or args[0] not in KINDS or args[1] not in ("float32", "float64"):
        print("usage: python -m optimize.projectors.compile_worker separable float32|float64 "
              "OPERATION", file=sys.stderr)
        return 2
    from optimize.projectors.base import OPERATIONS, exercise
    from optimize.projectors.separable import MatrixFreeProjector

    if args[2] not in OPERATIONS:
        print(f"unknown operation {args[2]!r}; one of {', '.join(OPERATIONS)}", file=sys.stderr)
        return 2
    exercise(MatrixFreeProjector.tiny(np.dtype(args[1])), args[2])
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
