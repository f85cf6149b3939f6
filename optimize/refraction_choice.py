"""Choose the refraction model by its measured effect on the views.

The paraxial model (each slab an air gap of ``d / n``) is as fast as air; the exact one costs a
few times more per iteration. Its geometric error (:func:`optimize.refraction.paraxial_error`)
does not say whether it matters: a fraction of a layer pixel costs nothing on a scene whose
depth exceeds the display's depth of field (the solve ends near 23 dB whatever the model) and
costs many dB on a scene the display can show exactly (the solve would reach 55 dB). So the
choice is made from the views themselves:

1. *probe*: a short paraxial solve (:data:`PROBE_ITERATIONS` SART iterations) on a spread
   subset of the views (at most :data:`PROBE_VIEWS` per axis, corners included) — its PSNR
   ``p`` is a lower bound of what the solve will reach;
2. *effect*: the probe's layers are projected with both models, and the PSNR ``m`` between
   the two sets of views measures how far apart the models are on this scene's layers;
3. *rule*: the exact model where ``m < p + MARGIN_DB``. The two models' difference adds to the
   solve's error; with the margin (15 dB: the difference is then at least ~3 % of the error
   energy of the probe, and more of the final solve's, which ends higher) the paraxial model
   is kept only where its difference is invisible in the result.

The measurement costs about ``PROBE_ITERATIONS + 2`` iterations on the probe's views (a few
percent of the solve on a large grid); ``plan.json`` records it.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from optimize.display import Display
from optimize.lightfield import Geometry, select_views
from optimize.metrics import psnr
from optimize.problem import prepare_problem
from optimize.projector import make_projector
from optimize.rays import Interpolation

#: SART iterations of the probe solve.
PROBE_ITERATIONS = 5
#: Views per axis of the probe (evenly spread, the first and last included).
PROBE_VIEWS = 3
#: The exact model is used where the models' difference is less than this far above the
#: probe's PSNR (dB).
MARGIN_DB = 15.0


@dataclass(frozen=True)
class RefractionEffect:
    """What the probe measured (see the module docstring).

    Attributes
    ----------
    probe_psnr_db
        PSNR of the paraxial probe solve against its views (the solver model's).
    models_psnr_db
        PSNR between the paraxial and the exact views of the probe's layers.
    views
        The probe's view rows and columns (indices of the light field's grid).
    iterations, seconds
        Probe iterations and the measurement's wall time.
    """

    probe_psnr_db: float
    models_psnr_db: float
    views: tuple[tuple[int, ...], tuple[int, ...]]
    iterations: int
    seconds: float

    @property
    def exact_needed(self) -> bool:
        """``True`` where the paraxial model's difference would show (the rule)."""
        return self.models_psnr_db < self.probe_psnr_db + MARGIN_DB

    def to_dict(self) -> dict:
        """JSON-ready form (``plan.json`` → ``refraction.effect``)."""
        return {"probe_psnr_db": round(self.probe_psnr_db, 3),
                "models_psnr_db": round(self.models_psnr_db, 3), "margin_db": MARGIN_DB,
                "probe_views": [list(self.views[0]), list(self.views[1])],
                "probe_iterations": self.iterations, "seconds": round(self.seconds, 3),
                "exact_needed": self.exact_needed}


def _spread(count: int, most: int) -> tuple[int, ...]:
    """Up to ``most`` indices of ``range(count)``, evenly spread, first and last included."""
    if count <= most:
        return tuple(range(count))
    return tuple(int(v) for v in np.unique(np.round(np.linspace(0, count - 1, most)).astype(int)))


def measure_refraction_effect(geometry: Geometry, display: Display, views: tuple[int, int],
                              resolution: tuple[int, int], light_field: np.ndarray,
                              interpolation: Interpolation = "bilinear",
                              iterations: int = PROBE_ITERATIONS,
                              probe_views: int = PROBE_VIEWS) -> RefractionEffect:
    """Probe the paraxial model's effect on this light field (see the module docstring).

    ``light_field`` is the ``(U, V, S, T, C)`` array (only the probe's views are read).
    """
    from optimize.solvers.base import StopRules
    from optimize.solvers.sart import sart  # local: the solvers import the projectors

    t0 = time.perf_counter()
    rows, cols = _spread(views[0], probe_views), _spread(views[1], probe_views)
    geo = select_views(geometry, list(rows), list(cols), views)
    sub = (len(rows), len(cols))
    data = np.ascontiguousarray(np.asarray(light_field)[np.ix_(rows, cols)], dtype=np.float32)
    paraxial = make_projector(geo, display, sub, resolution, interpolation, refraction="paraxial")
    result = sart(prepare_problem(paraxial, data), rules=StopRules(iterations=iterations))
    alpha = result.absorbance
    exact = make_projector(geo, display, sub, resolution, interpolation, refraction="exact")
    a = paraxial.emitted(alpha)
    b = exact.emitted(alpha)
    return RefractionEffect(float(result.final.psnr_db), float(psnr(a, b)), (rows, cols),
                            iterations, time.perf_counter() - t0)
