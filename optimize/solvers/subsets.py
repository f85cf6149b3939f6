"""Ordered subsets of views: which views form each subset, and their sub-problems.

A subset is a set of whole view rows (or, for a light field with one view row, whole view
columns): the fused kernels parallelise over (view row, image row), so a subset of rows keeps
them as efficient as the full grid. The sub-projector is built from the full projector's
per-axis tables, sliced to the subset's views, so it is exactly the rows of ``P`` that belong
to those views, whatever the geometry.

Orderings (as in TIGRE's ``OrderStrategy``): the view lines are put in an order, then cut
into consecutive blocks.

* ``ordered``: natural order; blocks are neighbouring views.
* ``random``: a seeded random permutation; the block order is reshuffled every cycle.
* ``angular-distance``: greedy maximum distance (each next line the farthest from all lines
  taken so far), so every block spans the whole baseline and consecutive blocks differ most.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from optimize.choices import ORDERINGS
from optimize.problem import Problem
from optimize.projectors import Projector
from optimize.validation import require_int_at_least


def angular_distance_order(count: int) -> list[int]:
    """Greedy max-min-distance order of ``count`` evenly spaced lines, starting with line 0."""
    order = [0]
    remaining = list(range(1, count))
    while remaining:
        best = max(remaining, key=lambda c: (min(abs(c - o) for o in order), -c))
        order.append(best)
        remaining.remove(best)
    return order


def view_line_blocks(lines: int, subsets: int, ordering: str,
                     rng: np.random.Generator | None = None) -> list[np.ndarray]:
    """Cut ``lines`` view lines into ``subsets`` blocks according to ``ordering``.

    Each block is returned sorted (so sub-problems slice in increasing order).
    """
    if ordering not in ORDERINGS:
        raise ValueError(f"unknown subset ordering {ordering!r}; "
                         f"choose one of {', '.join(ORDERINGS)}")
    require_int_at_least("subsets", subsets, 1)
    if subsets > lines:
        raise ValueError(f"subsets ({subsets}) cannot exceed the number of view lines ({lines})")
    if ordering == "ordered":
        order = list(range(lines))
    elif ordering == "random":
        order = [int(v) for v in (rng or np.random.default_rng(0)).permutation(lines)]
    else:
        order = angular_distance_order(lines)
    bounds = np.linspace(0, lines, subsets + 1).round().astype(int)
    return [np.sort(np.asarray(order[bounds[m]:bounds[m + 1]], dtype=np.intp))
            for m in range(subsets)]


def subset_projector(projector: Projector, view_rows: np.ndarray | None,
                     view_cols: np.ndarray | None) -> Projector:
    """The rows of ``P`` that belong to the views ``view_rows × view_cols`` (``None``: all)."""
    return projector.restrict_views(view_rows, view_cols)


@dataclass
class SubProblem:
    """One subset: its projector, targets (``None``: derived from the light field on the fly),
    light field and SART step ``λ / column sums``."""

    projector: Projector
    target: np.ndarray | None
    linear: np.ndarray
    inverse_column_sums: np.ndarray
    lines: np.ndarray


def split_problem(problem: Problem, subsets: int, ordering: str,
                  rng: np.random.Generator | None = None) -> tuple[list[SubProblem], int]:
    """Split ``problem`` into view subsets; returns them and the axis (0 rows, 1 columns)."""
    u_count, v_count = problem.projector.layout.views
    axis = 0 if (u_count >= subsets and u_count > 1) or v_count < subsets else 1
    lines = (u_count, v_count)[axis]
    blocks = view_line_blocks(lines, subsets, ordering, rng)
    out: list[SubProblem] = []
    stored = problem.stored_target  # None: each subset derives its rays' targets on the fly
    for block in blocks:
        if axis == 0:
            sub = subset_projector(problem.projector, block, None)
            target = None if stored is None else np.ascontiguousarray(stored[block])
            linear = np.ascontiguousarray(problem.linear[block])
        else:
            sub = subset_projector(problem.projector, None, block)
            target = None if stored is None else np.ascontiguousarray(stored[:, block])
            linear = np.ascontiguousarray(problem.linear[:, block])
        cs = sub.column_sums()
        inv = np.zeros(cs.shape, dtype=sub.dtype)
        np.divide(1.0, cs, out=inv, where=cs > 0)
        out.append(SubProblem(sub, target, linear, problem.hold_fixed(inv[..., None]), block))
    return out, axis
