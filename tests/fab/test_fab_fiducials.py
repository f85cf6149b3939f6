"""Fiducials: render the PDF at the profile dpi and find every marker where the sidecar says."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from fab_testutil import TOL_PX, detect, make_result, render, to_px

from fab.errors import LayoutError
from fab.fiducials import fiducial_layout, marker_bits
from fab.mask_pdf import write_mask_pdf


def test_slots_are_disjoint_and_clear_of_mask_and_crosses():
    for w, h, n in [(30, 20, 3), (100, 80, 10), (12, 12, 2), (180, 40, 6)]:
        lay = fiducial_layout(w, h, n, 25.4 / 600)
        m = lay.marker_mm
        boxes = [(s.x, s.y, s.x + m, s.y + m) for s in lay.slots]
        for a, b in itertools.combinations(boxes, 2):
            overlap = min(a[2], b[2]) - max(a[0], b[0]), min(a[3], b[3]) - max(a[1], b[1])
            assert min(overlap) < -0.5 * lay.spacing_mm, "markers need a quiet zone between"
        for x0, y0, x1, y1 in boxes:
            g = lay.gap_mm - 1e-6  # markers may touch the gap's outer edge, not enter it
            inside = x1 > -g and x0 < w + g and y1 > -g and y0 < h + g
            assert not inside, "a marker covers the mask or its clear gap"
            for cx, cy in lay.crosses:
                a = lay.cross_arm_mm
                assert not (x0 < cx + a and x1 > cx - a and y0 < cy + a and y1 > cy - a)
        counts = np.bincount(lay.owner, minlength=n)
        assert counts.min() >= 4 and counts.min() == counts.max()
        assert len({s.index for s in lay.slots}) == len(lay.slots)


def test_marker_bits_match_opencv():
    img = np.kron(~marker_bits(17) * 255, np.ones((10, 10))).astype(np.uint8)
    found = detect(np.pad(img, 20, constant_values=255))
    assert list(found) == [17]


def test_too_many_sheets_for_the_rings_is_refused():
    with pytest.raises(LayoutError, match="fiducials"):
        fiducial_layout(5, 5, 60, 25.4 / 150, max_rings=1)


def test_every_marker_found_on_the_page_at_the_sidecar_position(tmp_path, result, profile):
    out = tmp_path / "masks.pdf"
    meta = write_mask_pdf(result, profile, out)
    page = render(out, profile.dpi)
    found = detect(page)
    expected = {m["id"]: np.array(m["page_corners_mm"]) for s in meta["sheets"]
                for m in s["markers"]}
    assert set(found) == set(expected)
    for i, mm in expected.items():
        err = np.abs(found[i] - to_px(mm, profile.dpi)).max()
        assert err <= TOL_PX, f"marker {i} off by {err:.2f} px"
    assert all(len(s["markers"]) >= 4 for s in meta["sheets"])


@pytest.mark.parametrize("mirror,double", [(False, False), (True, True)])
def test_every_layer_visible_through_the_assembled_stack(tmp_path, profile, mirror, double):
    """Multiply the sheets' renders as a stack (viewer's view) and detect all markers."""
    prof = profile.with_changes(mirror=mirror, double_print=double)
    res = make_result(tmp_path / "r", n=4, h=16, w=24, size_mm=(32.0, 48.0), seed=3)
    out = tmp_path / "stack.pdf"
    meta = write_mask_pdf(res, prof, out, sheet="A3")
    k = prof.dpi / 25.4
    pages = {p: render(out, prof.dpi, p).astype(np.float64) / 255 for p in range(meta["pages"])}
    stack = None
    for s in meta["sheets"]:
        bx, by, bw, bh = (round(v * k) for v in s["block_mm"])
        assert np.allclose(np.array(s["block_mm"][:2]) * k, (bx, by), atol=1e-6), "on the grid"
        crop = pages[s["page"]][by:by + bh, bx:bx + bw]
        if s["mirrored"]:
            crop = crop[:, ::-1]  # the viewer sees a mirrored print through the film
        stack = crop if stack is None else stack * crop
    image = np.rint(stack * 255).astype(np.uint8)
    found = detect(image)
    n_markers = sum(len(s["markers"]) for s in meta["sheets"])
    assert len(found) == n_markers
    for s in meta["sheets"]:
        bx, by, bw, _ = s["block_mm"]
        for m in s["markers"]:
            mm = np.array(m["page_corners_mm"]) - (bx, by)
            if s["mirrored"]:
                mm[:, 0] = bw - mm[:, 0]
            err = np.abs(found[m["id"]] - to_px(mm, prof.dpi)).max()
            assert err <= TOL_PX, f"sheet {s['sheet']} marker {m['id']} off by {err:.2f} px"
            # layer frame = page frame shifted by the mask's viewer-side top-left corner
            x0 = s["mask_page_mm"][0] - bx
            if s["mirrored"]:
                x0 = bw - x0 - s["mask_page_mm"][2]
            lf = np.array(m["corners_mm"]) + np.array([x0, s["mask_page_mm"][1] - by])
            assert np.allclose(lf, mm, atol=1e-4)
