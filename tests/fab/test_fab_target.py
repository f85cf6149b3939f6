"""Calibration target: wedges, spread patterns, rulers, pitch test and fiducials, parsed back."""

from __future__ import annotations

import json

import numpy as np
import pdfplumber
import pikepdf
import pytest
from fab_testutil import detect, render, to_px

from fab.errors import LayoutError
from fab.target import WEDGE_CHANNELS, target_sidecar_path, write_target

PT = 25.4 / 72


@pytest.fixture
def target(tmp_path, profile):
    out = tmp_path / "target.pdf"
    meta = write_target(profile, out)
    return out, meta


def test_sidecar_lists_21_steps_per_channel_white_to_full_ink(target):
    out, meta = target
    assert json.loads(target_sidecar_path(out).read_text()) == json.loads(json.dumps(meta))
    for ch in WEDGE_CHANNELS:
        vals = [p["value"] for p in meta["patches"] if p["channel"] == ch]
        assert len(vals) >= 21 and vals[0] == 1.0 and vals[-1] == 0.0
        assert np.all(np.diff(vals) < 0)


def test_patches_print_their_values_at_the_profile_dpi(target, profile):
    out, meta = target
    page = render(out, profile.dpi)
    for p in meta["patches"]:
        x, y, w, h = p["rect_mm"]
        k = profile.dpi / 25.4
        r0, c0 = round(y * k), round(x * k)
        patch = page[r0 + 2:r0 + round(h * k) - 2, c0 + 2:c0 + round(w * k) - 2]
        v8 = round(p["value"] * 255)
        if p["channel"] == "gray":
            assert np.all(patch == v8), f"gray step {p['step']}"
        else:
            assert patch.std() == 0  # uniform patch
    # every raster element is embedded at exactly the profile's dpi, losslessly
    with pdfplumber.open(out) as pdf, pikepdf.open(out) as pk:
        images = pdf.pages[0].images
        assert len(images) == 4 + 2 + 6
        for im in images:
            w_px, h_px = im["srcsize"]
            assert (im["x1"] - im["x0"]) * PT == pytest.approx(w_px * profile.pixel_mm, abs=0.01)
            assert (im["bottom"] - im["top"]) * PT == pytest.approx(h_px * profile.pixel_mm,
                                                                     abs=0.01)
        for _, xo in pk.pages[0].Resources.XObject.items():
            assert str(xo.Filter) in ("/FlateDecode", "[ /FlateDecode ]")
            assert bool(xo.Interpolate) is False


def test_rulers_are_100_mm(target):
    out, meta = target
    with pdfplumber.open(out) as pdf:
        lines = pdf.pages[0].lines
    lengths = [max(abs(ln["x1"] - ln["x0"]), abs(ln["bottom"] - ln["top"])) * PT for ln in lines]
    assert sum(abs(v - 100.0) < 0.01 for v in lengths) == 2
    (a, b), (c, d) = meta["rulers_mm"]
    assert b[0] - a[0] == pytest.approx(100.0) and d[1] - c[1] == pytest.approx(100.0)


def test_pitch_gratings_have_their_period(target, profile):
    out, meta = target
    page = render(out, profile.dpi)
    k = profile.dpi / 25.4
    for g in meta["pitch_tests"]:
        x, y, w, h = g["rect_mm"]
        r0, c0 = round(y * k), round(x * k)
        block = page[r0:r0 + round(h * k), c0:c0 + round(w * k)]
        line = block[block.shape[0] // 2] if g["vertical_lines"] else block[:, block.shape[1] // 2]
        per = g["period_px"]
        expect = np.where(np.arange(line.size) % per < per // 2, 0, 255)
        assert np.array_equal(line, expect)


def test_target_fiducials_detected_where_the_sidecar_says(target, profile):
    out, meta = target
    found = detect(render(out, profile.dpi))
    assert sorted(found) == [m["id"] for m in meta["markers"]]
    for m in meta["markers"]:
        assert np.abs(found[m["id"]] - to_px(m["corners_mm"], profile.dpi)).max() <= 0.5


def test_target_too_small_sheet_and_too_few_steps(tmp_path, profile):
    with pytest.raises(LayoutError, match="--sheet A5"):
        write_target(profile, tmp_path / "t.pdf", sheet="A5")
    with pytest.raises(LayoutError, match="steps must be >= 21"):
        write_target(profile, tmp_path / "t.pdf", steps=11)
    assert list(tmp_path.iterdir()) == []
