"""Layers kept as printed while the others are solved (issue 18): every solver leaves them."""

from __future__ import annotations

import numpy as np
import pytest

from optimize.display import Display
from optimize.lightfield import PerspectiveGeometry
from optimize.poses import LayerPose
from optimize.problem import prepare_problem
from optimize.projectors import make_projector
from optimize.solvers.base import StopRules
from optimize.solvers.registry import run_solver

D = Display(3, 12, 12, 12.0, 12.0, 6.0, poses=(LayerPose(), LayerPose(0.3, -0.2, 2.0, 0.0),
                                                LayerPose()))


def _problem(fixed=None):
    rng = np.random.default_rng(2)
    proj = make_projector(PerspectiveGeometry(6.0, 6.0, 150.0), D, (3, 3), (12, 12))
    truth = rng.uniform(0.0, 1.5, (3, 12, 12, 1)).astype(np.float32)
    lf = np.exp(-proj.forward(truth))
    return prepare_problem(proj, lf, fixed), truth


@pytest.mark.parametrize("solver", ["sart", "fista", "os-sart", "transmittance"])
def test_fixed_layers_never_move(solver):
    _p, truth = _problem()
    problem, _ = _problem(((0,), truth))
    result = run_solver(solver, problem, rules=StopRules(8), relaxation=None, initial=None)
    assert np.array_equal(result.absorbance[0], truth[0])
    assert np.abs(result.absorbance[1:]).max() > 0.1  # the others were solved
    assert result.final.psnr_db > result.history[0].psnr_db


def test_every_layer_fixed_is_refused():
    _p, truth = _problem()
    with pytest.raises(ValueError, match="every layer is fixed"):
        _problem(((0, 1, 2), truth))


def test_lsq_solves_the_free_layers_around_the_fixed_ones():
    """lsq_linear takes no equal bounds: it solves the free columns against the target less
    the fixed layers' product; on a consistent problem that is the exact answer."""
    _p, truth = _problem()
    problem, _ = _problem(((0,), truth))
    result = run_solver("lsq", problem, rules=StopRules(50), relaxation=None, initial=None)
    assert np.array_equal(result.absorbance[0], truth[0])
    assert result.final.psnr_db > 45.0, result.final.psnr_db
    # every ray's error is tiny, and the free layers are the truth where rays constrain them
    reached = problem.inverse_column_sums[1:, ..., 0] > 0
    assert np.abs(result.absorbance[1:] - truth[1:])[reached].max() < 0.05
