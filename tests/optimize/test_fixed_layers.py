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


def test_lsq_and_every_layer_fixed_are_refused():
    _p, truth = _problem()
    with pytest.raises(ValueError, match="every layer is fixed"):
        _problem(((0, 1, 2), truth))
    problem, _ = _problem(((0,), truth))
    with pytest.raises(ValueError, match="lsq cannot keep layers fixed"):
        run_solver("lsq", problem, rules=StopRules(1), relaxation=None, initial=None)
