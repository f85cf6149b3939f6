"""optimize.choices holds what the parsers need of the solve's options without the code behind
them (issue 17); the implementations read them from there, and must agree with them."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import optimize.choices as choices
from optimize import as_printed, plan, projectors
from optimize.solvers import registry, subsets

ROOT = Path(__file__).resolve().parents[2]


def test_the_choices_are_those_the_implementations_accept():
    assert choices.SOLVER_NAMES == tuple(registry.SOLVERS) == registry.SOLVER_NAMES
    # (defined twice until optimize/projectors/factory.py imports it from optimize.choices)
    assert choices.PROJECTOR_KINDS == projectors.PROJECTOR_KINDS
    assert subsets.ORDERINGS is choices.ORDERINGS
    assert plan.PRINT_MODEL_CHOICES is choices.PRINT_MODEL_CHOICES
    assert as_printed.DEFAULT_VIEW_SAMPLES == choices.DEFAULT_VIEW_SAMPLES
    assert as_printed.PrintModel().view_samples == choices.DEFAULT_VIEW_SAMPLES


def test_importing_the_choices_imports_nothing_else():
    # (the package's own __init__ sets the threads' wait policy first)
    code = ("import json, sys\nimport optimize\nbefore = set(sys.modules)\nimport optimize.choices\n"
            "print(json.dumps(sorted(set(sys.modules) - before)))\n")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          env={**os.environ, "PYTHONPATH": str(ROOT)}, timeout=120, check=True)
    assert json.loads(proc.stdout) == ["optimize.choices"]
