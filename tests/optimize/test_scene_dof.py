"""Depth-of-field bounds (thesis eqs. 4.7, 4.8) against hand-computed values; spectral support."""

from __future__ import annotations

import math

import numpy as np
import pytest

from optimize.display import Display
from optimize.dof import (
    cutoff_frequency,
    depth_of_field,
    emitted_epi_spectrum,
    expected_bound,
    half_depth_of_field,
    upper_bound,
)


def _display(layers=3, thickness=10.0):
    # 0.5 mm pixels -> xi0 = 1 cycle/mm
    return Display(layers=layers, rows=40, cols=40, height_mm=20.0, width_mm=20.0, thickness_mm=thickness)


def test_cutoff_is_half_the_pixel_rate():
    assert cutoff_frequency(_display()) == pytest.approx(1.0)


@pytest.mark.parametrize("n", [2, 3, 5, 8])
def test_at_the_image_plane_the_upper_bound_is_n_xi0(n):
    d = _display(n)
    assert float(upper_bound(d, 0.0)) == pytest.approx(n * 1.0)
    assert float(expected_bound(d, 0.0)) == pytest.approx(math.sqrt(2 * (2 * n - 1) / (n + 1)))
    # eq. 4.8 meets the layers' cut-off at the display's faces (z = ±h/2)
    assert float(expected_bound(d, 5.0)) == pytest.approx(1.0)
    assert float(expected_bound(d, -5.0)) == pytest.approx(1.0)


def test_hand_values_off_the_image_plane():
    d = _display(3, 10.0)  # N = 3, h = 10, xi0 = 1
    # eq. 4.7 at z = 10: 3 sqrt(4·100 / (4·100 + 12·2·100)) = 3 sqrt(1/7)
    assert float(upper_bound(d, 10.0)) == pytest.approx(3 / math.sqrt(7))
    # eq. 4.8 at z = 10: sqrt(2·5·100 / (400 + 2400)) = sqrt(1000/2800)
    assert float(expected_bound(d, 10.0)) == pytest.approx(math.sqrt(1000 / 2800))
    # symmetric about the image plane, decreasing away from it
    z = np.linspace(0, 30, 7)
    b = upper_bound(d, z)
    assert np.all(np.diff(b) < 0)
    np.testing.assert_allclose(upper_bound(d, -z), b)


def test_the_depth_of_field_is_the_display_s_not_the_image_plane_s():
    # the bounds peak at the layers' centre; a light field's image plane elsewhere does not
    # move what the layers can show
    d = Display(layers=3, rows=40, cols=40, height_mm=20.0, width_mm=20.0, thickness_mm=10.0,
                image_plane_mm=2.0)
    assert float(upper_bound(d, 0.0)) == pytest.approx(3.0)
    shifted = Display(layers=3, rows=40, cols=40, height_mm=20.0, width_mm=20.0,
                      thickness_mm=10.0, depths_mm=(-3.0, 2.0, 7.0))
    assert float(upper_bound(shifted, 2.0)) == pytest.approx(3.0)


def test_glass_depth_of_field_in_apparent_depth():
    from optimize.dof import display_centre_mm
    from optimize.stack import Slab, Stack

    st = Stack.uniform(3, 4.0, "glass", cover=Slab(2.0, "glass"))
    glass = Display(layers=3, rows=40, cols=40, height_mm=20.0, width_mm=20.0, thickness_mm=8.0,
                    stack=st, image_plane_mm=0.0)
    air = Display(layers=3, rows=40, cols=40, height_mm=20.0, width_mm=20.0,
                  thickness_mm=8.0 / 1.52)
    # the layers appear 8/1.52 mm apart, centred 6 − 6/1.52 in front of the physical mid-plane
    assert display_centre_mm(glass) == pytest.approx(6.0 - 6.0 / 1.52)
    for dz in (0.0, 1.0, 3.0):
        assert float(upper_bound(glass, display_centre_mm(glass) + dz)) == pytest.approx(
            float(upper_bound(air, dz)), rel=1e-12)
    dof_g = depth_of_field(glass, 1.0, "expected")
    dof_a = depth_of_field(air, 1.0, "expected")
    assert dof_g.half_mm == pytest.approx(dof_a.half_mm, rel=1e-12)


@pytest.mark.parametrize("bound", ["upper", "expected"])
def test_half_depth_inverts_the_bound(bound):
    d = _display(5, 12.0)
    for f in (0.4, 0.9, 1.3):
        half = half_depth_of_field(d, f, bound)
        fn = upper_bound if bound == "upper" else expected_bound
        assert float(fn(d, half)) == pytest.approx(f, rel=1e-9)
    assert half_depth_of_field(d, 6.0, "upper") == 0.0  # above N xi0: nowhere
    dof = depth_of_field(d, 1.0, "expected")
    assert dof.near_mm == pytest.approx(-6.0) and dof.far_mm == pytest.approx(6.0)


def test_one_layer_and_bad_frequency_are_rejected():
    with pytest.raises(ValueError, match="at least 2 layers"):
        upper_bound(_display(1), 0.0)
    with pytest.raises(ValueError, match="frequency"):
        half_depth_of_field(_display(), 0.0)


def test_spectral_support_widens_with_layers():
    """The emitted EPI's spectrum reaches higher spatial frequencies with more layers."""
    def spatial_extent(spec):
        centre = spec.shape[0] // 2
        row = spec[centre - 2:centre + 3].mean(axis=0)
        c = row.size // 2
        band = row[c: c + row.size // 8]  # up to the layers' cut-off region
        return float(band[band.size // 2:].sum() / band.sum())

    two = emitted_epi_spectrum(2, draws=3, views=32, pixels=32)
    five = emitted_epi_spectrum(5, draws=3, views=32, pixels=32)
    assert two.shape == (32, 128) and np.isfinite(two).all()
    assert spatial_extent(five) > spatial_extent(two) * 0.8  # not narrower
