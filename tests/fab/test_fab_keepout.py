"""Marker keep-out zones (issue 13, part 4): nothing but masks and markers is printed where
another layer's markers are seen through the stack, for lines of sight up to 30°.

The PDF is rendered back (pdftocairo, through :func:`calibration.printed.rasterise_mask_pdf`)
and every inked pixel that is not a mask pixel or one of the sheet's own markers is checked
against the zones of every other sheet, computed here from the stack with Snell's law.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pdfplumber
import pytest
from fab_testutil import make_result

from calibration.printed import rasterise_mask_pdf
from fab.errors import LayoutError
from fab.keepout import lateral_shift_mm, layer_parallax_mm
from fab.mask_pdf import write_mask_pdf
from fab.result_dir import load_result, write_result
from optimize.resultdir import ResultRecord, write_result_json
from optimize.stack import Slab, Stack
from tests.support import require_tool

GLASS = Stack.uniform(4, 4.0, "glass", cover=Slab(2.0, 1.52), back=Slab(2.0, 1.52))
PX_PER_MM = 10.0  # 0.1 mm: pdftocairo anti-aliases the vector drawing at this pitch


def _snell(d_mm: float, n: float, deg: float) -> float:
    return d_mm * math.tan(math.asin(math.sin(math.radians(deg)) / n))


def test_parallax_is_snell_summed_over_the_slabs():
    assert lateral_shift_mm([(4.0, 1.0)], 30.0) == pytest.approx(4.0 * math.tan(math.pi / 6))
    assert lateral_shift_mm([(4.0, 1.52), (3.0, 1.0)], 20.0) == pytest.approx(
        _snell(4.0, 1.52, 20.0) + 3.0 * math.tan(math.radians(20.0)))
    p = layer_parallax_mm(GLASS.layer_depths(), GLASS, 30.0)
    assert p[0, 3] == pytest.approx(3 * _snell(4.0, 1.52, 30.0)) and p[0, 3] == pytest.approx(
        4.18, abs=0.01)
    assert p[1, 2] == p[2, 1] == pytest.approx(_snell(4.0, 1.52, 30.0)) and p[2, 2] == 0.0
    air = layer_parallax_mm([-6.0, -2.0, 2.0, 6.0], None, 30.0)  # no stack: air between depths
    assert air[0, 3] == pytest.approx(12.0 * math.tan(math.radians(30.0)))


def _glass_result(root, stack=GLASS, size_mm=(36.0, 48.0)):
    write_result(root, np.random.default_rng(1).uniform(0.2, 1.0, (4, 18, 24, 1)), size_mm,
                 list(stack.layer_depths()))
    meta = json.loads((root / "result.json").read_text())
    meta["display"]["stack"] = stack.to_dict()
    meta["display"]["thickness_mm"] = stack.thickness_mm
    write_result_json(root / "result.json", ResultRecord.from_dict(meta))
    layers = load_result(root)
    assert layers.stack == stack
    return layers


def _ink_outside_own_marks(sheet, meta, img, origin):
    """Layer-frame positions (mm) of inked pixels that are neither mask nor own markers."""
    h, w = meta["layer_size_mm"]
    rows, cols = img.shape[:2]
    ys = origin[1] + (np.arange(rows) + 0.5) / PX_PER_MM
    xs = origin[0] + (np.arange(cols) + 0.5) / PX_PER_MM
    ink = img[..., 0] < 0.97
    in_mask = (ys[:, None] >= -0.15) & (ys[:, None] <= h + 0.15) & (xs[None] >= -0.15) & \
        (xs[None] <= w + 0.15)
    ink &= ~in_mask
    for m in sheet["markers"]:
        c = np.asarray(m["corners_mm"])
        (x0, y0), (x1, y1) = c.min(axis=0) - 0.15, c.max(axis=0) + 0.15
        ink &= ~((ys[:, None] >= y0) & (ys[:, None] <= y1) & (xs[None] >= x0) & (xs[None] <= x1))
    r, c = np.nonzero(ink)
    return ink, np.column_stack([xs[c], ys[r]])


def _distance_to_markers_mm(sheet, points):
    """Distance (mm) of every point ``(N, 2)`` to the nearest marker square of ``sheet``."""
    sq = np.array([[*np.min(m["corners_mm"], axis=0), *np.max(m["corners_mm"], axis=0)]
                   for m in sheet["markers"]])
    px, py = points[:, :1], points[:, 1:]
    dx = np.maximum(0.0, np.maximum(sq[None, :, 0] - px, px - sq[None, :, 2]))
    dy = np.maximum(0.0, np.maximum(sq[None, :, 1] - py, py - sq[None, :, 3]))
    return np.hypot(dx, dy).min(axis=1)


@pytest.mark.parametrize("case", ["glass", "air-12mm", "mirrored-double"])
def test_nothing_printed_crosses_another_layers_marker_zone(tmp_path, profile, case):
    require_tool("pdftocairo", "apt-get install poppler-utils")
    prof = profile
    if case == "glass":
        layers = _glass_result(tmp_path / "r")
    elif case == "air-12mm":
        res = make_result(tmp_path / "r", n=4, h=18, w=24, size_mm=(36.0, 48.0))
        write_result(tmp_path / "r", res.transmittance, (36.0, 48.0), [0.0, 4.0, 8.0, 12.0])
        layers = load_result(tmp_path / "r")
    else:
        layers = make_result(tmp_path / "r", n=3, h=12, w=18, size_mm=(24.0, 36.0))
        prof = profile.with_changes(mirror=True, double_print=True)
    out = tmp_path / "masks.pdf"
    meta = write_mask_pdf(layers, prof, out, sheet="A3")
    keep = meta["keep_out"]
    assert keep["view_angle_deg"] == 30.0
    assert keep["detection_margin_mm"] == pytest.approx(meta["marker_size_mm"] / 6, abs=1e-6)
    n_layers = layers.n_layers
    expect = layer_parallax_mm(layers.layer_z_mm, layers.stack, 30.0)
    assert np.allclose(keep["parallax_mm"], expect, atol=1e-6)
    printed = rasterise_mask_pdf(out, meta, PX_PER_MM, prof)
    checked = 0
    for sheet, tex in zip(meta["sheets"], printed.sheets):
        _, points = _ink_outside_own_marks(sheet, meta, tex.image, np.asarray(tex.origin_mm))
        assert points.shape[0] > 2000, "labels, crosses, scale bar and caption are printed"
        for other in meta["sheets"]:
            dist = _distance_to_markers_mm(other, points)
            need = keep["detection_margin_mm"] + (
                keep["parallax_mm"][sheet["layer"]][other["layer"]] if other is not sheet
                else 0.0)
            # anti-aliased edges: one render pixel of slack
            assert dist.min() >= need - 1.5 / PX_PER_MM, (case, sheet["sheet"], other["sheet"],
                                                           dist.min(), need)
            checked += 1
    # the zones reach past the rings by the parallax across the stack
    x0, _, x1, _ = keep["extent_mm"]
    assert x1 - x0 >= meta["layer_size_mm"][1] + 2 * float(np.max(expect))
    assert checked == len(meta["sheets"]) ** 2
    assert n_layers == len(keep["parallax_mm"])
    side = json.loads(out.with_name("masks.fiducials.json").read_text())
    assert side["keep_out"] == keep
    assert all(s["marker_keep_out_mm"] >= keep["detection_margin_mm"] for s in side["sheets"])


def test_labels_are_still_there_and_readable(tmp_path, profile):
    layers = _glass_result(tmp_path / "r")
    out = tmp_path / "masks.pdf"
    write_mask_pdf(layers, profile, out, sheet="A3")
    with pdfplumber.open(out) as pdf:
        text = pdf.pages[0].extract_text()
    for s in ("LAYER 1/4", "LAYER 4/4", "50 mm", "1 = nearest the backlight", "UNCALIBRATED"):
        assert s in text


def test_zones_grow_with_the_stack_and_the_angle(tmp_path, profile):
    layers = _glass_result(tmp_path / "g")
    air = _glass_result(tmp_path / "a", Stack.uniform(4, 4.0, "air", cover=Slab(2.0, 1.52)))
    thin = _glass_result(tmp_path / "t", Stack.uniform(4, 1.0, "glass"))
    sizes = {}
    for name, lay, deg in (("glass", layers, 30.0), ("air", air, 30.0), ("thin", thin, 30.0),
                           ("glass-45", layers, 45.0), ("glass-0", layers, 0.0)):
        meta = write_mask_pdf(lay, profile, tmp_path / f"{name}.pdf", sheet="A3",
                              view_angle_deg=deg)
        sizes[name] = meta["sheets"][0]["block_mm"][2]
        assert meta["keep_out"]["view_angle_deg"] == deg
    # 12 mm of air shifts more than 12 mm of glass, which shifts more than 3 mm of glass
    assert sizes["air"] > sizes["glass"] > sizes["thin"]
    assert sizes["glass-45"] > sizes["glass"] > sizes["glass-0"]
    with pytest.raises(LayoutError, match=r"view angle must be in \[0, 90\)"):
        write_mask_pdf(layers, profile, tmp_path / "bad.pdf", view_angle_deg=95.0)


def test_a_sheet_too_small_for_the_zones_names_the_size_needed(tmp_path, profile):
    layers = _glass_result(tmp_path / "r", Stack.uniform(4, 6.0, "air"), size_mm=(150.0, 150.0))
    with pytest.raises(LayoutError, match=r"kept clear of the other layers' markers for views "
                                          r"up to 30°.*does not fit sheet A4.*needs a sheet of "
                                          r"at least (\d+) x (\d+) mm") as err:
        write_mask_pdf(layers, profile, tmp_path / "m.pdf", sheet="A4")
    w, h = (int(v) for v in err.value.args[0].split("at least ")[1].split(" mm")[0].split(" x "))
    meta = write_mask_pdf(layers, profile, tmp_path / "m.pdf", sheet=f"{w}x{h}")
    assert meta["pages"] == 4 and not list(tmp_path.glob("m.pdf.*"))
