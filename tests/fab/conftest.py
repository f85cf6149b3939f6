"""Fixtures for the fabrication tests: a low-dpi test profile and optimizer result folders."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from fab_testutil import TEST_DPI, make_result

from fab.profile import PrinterProfile, load_profile
from fab.result_dir import OptimizedLayers


@pytest.fixture
def profile() -> PrinterProfile:
    """The built-in profile at 150 dpi (grey tone curve only)."""
    return load_profile("generic-inkjet").with_changes(dpi=TEST_DPI)


@pytest.fixture
def rgb_profile(profile: PrinterProfile) -> PrinterProfile:
    """A profile with distinct red, green and blue curves."""
    g = profile.tone_curves["gray"]
    v = np.asarray(g.value)
    curves = {"gray": g}
    for name, gamma in (("red", 1.8), ("green", 2.2), ("blue", 2.6)):
        t = 0.08 + 0.92 * v**gamma
        curves[name] = type(g)(tuple(v), tuple(t))
    return profile.with_changes(tone_curves=curves, min_transmission=0.08)


@pytest.fixture
def result(tmp_path: Path) -> OptimizedLayers:
    """Three grey layers of 30 x 20 px, 30 x 20 mm."""
    return make_result(tmp_path / "result")
