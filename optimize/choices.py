"""The choices and defaults of the solve's options, without the code behind them.

The command-line parsers and the job specs (:mod:`layered3d.options`, :mod:`layered3d.spec`)
need these names to build ``--help`` and check a job, not the kernels, solvers and models
that implement them: importing those compiles nothing but loads numba and scipy, half a
second before ``layered3d optimize --help`` could answer (issue 17). The modules that
implement each choice import it from here (:mod:`optimize.as_printed`,
:mod:`optimize.solvers.registry`, :mod:`optimize.solvers.subsets`, :mod:`optimize.plan`), so
either name works; ``tests/optimize/test_choices.py`` checks these against the
implementations.

This module imports nothing.
"""

from __future__ import annotations

#: Rays per view pixel and axis of the as-printed model (``--view-samples``).
DEFAULT_VIEW_SAMPLES = 4

#: Registered solver names, in a stable order (:data:`optimize.solvers.registry.SOLVERS`).
SOLVER_NAMES: tuple[str, ...] = ("sart", "os-sart", "fista", "transmittance", "lsq")

#: Projector implementations (``--projector``; :func:`optimize.projectors.make_projector`).
PROJECTOR_KINDS: tuple[str, ...] = ("matrix-free", "matrix-free-2d", "explicit")

#: OS-SART subset orderings (``--ordering``; :mod:`optimize.solvers.subsets`).
ORDERINGS: tuple[str, ...] = ("ordered", "random", "angular-distance")

#: Whether the solve uses the as-printed model (``--print-model``; :mod:`optimize.plan`).
PRINT_MODEL_CHOICES: tuple[str, ...] = ("auto", "on", "off")
