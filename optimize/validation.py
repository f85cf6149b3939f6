"""Small input checks shared by the optimize package; each raises ``ValueError`` naming the input."""

from __future__ import annotations

import math
import numbers

import numpy as np


def require_positive(name: str, value: object) -> float:
    """Return ``value`` as float if it is a finite number > 0, else raise ``ValueError``."""
    if not isinstance(value, numbers.Real) or not math.isfinite(value) or value <= 0:
        raise ValueError(f"{name} must be a finite number > 0, got {value!r}")
    return float(value)


def require_finite(name: str, value: object) -> float:
    """Return ``value`` as float if it is a finite number, else raise ``ValueError``."""
    if not isinstance(value, numbers.Real) or not math.isfinite(value):
        raise ValueError(f"{name} must be a finite number, got {value!r}")
    return float(value)


def require_int_at_least(name: str, value: object, low: int) -> int:
    """Return ``value`` if it is an integer ≥ ``low``, else raise ``ValueError``."""
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < low:
        raise ValueError(f"{name} must be an integer >= {low}, got {value!r}")
    return int(value)


def require_finite_array(name: str, array: np.ndarray) -> None:
    """Raise ``ValueError`` naming ``name`` if ``array`` holds NaN or Inf (with a count)."""
    a = np.asarray(array)
    if a.dtype.kind in "biu" or a.size == 0:
        return
    if a.dtype.kind == "f" and np.isfinite(a.min()) and np.isfinite(a.max()):
        return  # min and max pass NaN on and show an Inf: two passes, no mask the size of a
    bad = ~np.isfinite(array)
    if bad.any():
        n_nan = int(np.isnan(array).sum())
        n_inf = int(bad.sum()) - n_nan
        first = tuple(int(i) for i in np.argwhere(bad)[0])
        raise ValueError(
            f"{name} holds {n_nan} NaN and {n_inf} Inf values (first at index {first})"
        )
