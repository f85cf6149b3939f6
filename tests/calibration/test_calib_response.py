"""The printer response measured from photos of the assembled stack, and the updated profile.

A stack is printed by a printer that prints darker than its profile says (transmittance
``t^1.3`` where ``t`` was asked for), photographed (synthetic camera: exposure, vignetting,
blur, noise, sRGB 8 bit), and the response is measured back through ``check-alignment
--update-profile``; the next print with the updated profile matches its simulation better.
"""

from __future__ import annotations

import json
import re
from dataclasses import replace

import numpy as np
import pytest

from calibration.compare import compare_with_simulation
from calibration.errors import CalibrationError
from calibration.geometry import Misalignment
from calibration.photo import decode, write_photo
from calibration.printed import rasterise_mask_pdf
from calibration.response import StackPhoto, fit_response, saturated_pixels
from calibration.synthetic import (
    orbit_poses,
    smooth_masks,
    stack_photo,
    synthetic_camera,
    write_printed_stack,
)
from fab.profile import PrinterProfile, ToneCurve, load_profile
from layered3d.cli import main

GAMMA = 1.3  # the printer prints t**GAMMA where t was asked for
TRUTH = {1: Misalignment(0.3, 0.0, 0.2, 0.0), 2: Misalignment(0.0, -0.25, 0.0, 0.0)}
PPM = 22.0


def darker(profile: PrinterProfile, gamma: float = GAMMA) -> PrinterProfile:
    """The printer as it really is: every curve's transmittance raised to ``gamma``."""
    curves = {k: ToneCurve(c.value, tuple(np.asarray(c.transmittance) ** gamma))
              for k, c in profile.tone_curves.items()}
    return profile.with_changes(tone_curves=curves,
                                min_transmission=profile.min_transmission ** gamma)


@pytest.fixture(scope="module")
def stack(tmp_path_factory):
    root = tmp_path_factory.mktemp("response")
    rng = np.random.default_rng(3)
    masks = smooth_masks(3, 60, 80, rng)
    files = write_printed_stack(root, masks, (30.0, 40.0), 6.0, px_per_mm=PPM)
    old = load_profile("generic-inkjet")
    true = darker(old)
    printed = rasterise_mask_pdf(files.pdf, files.sidecar, PPM, true)
    cam = synthetic_camera(960, 720, 1950.0)
    cam.save(root / "camera.json")
    poses = orbit_poses(files.layout, 260.0, [(0.0, 0.0), (18.0, 5.0)])
    photos, images = [], []
    for k, pose in enumerate(poses):
        img = stack_photo(files.layout, printed, cam, pose, TRUTH, rng)
        path = root / f"photo{k}.png"
        write_photo(path, img)
        photos.append(str(path))
        images.append(img)
    return {"root": root, "masks": masks, "files": files, "old": old, "true": true,
            "cam": cam, "poses": poses, "photos": photos, "images": images}


def shot(s, img, k=0, name="photo"):
    lin = decode(img)
    pose = s["poses"][k]
    cmp_ = compare_with_simulation(lin, s["cam"], pose, s["files"].layout, s["masks"], TRUTH)
    return StackPhoto(name, lin, saturated_pixels(img), pose, cmp_)


def test_cli_update_profile_recovers_the_darker_printer(stack, capsys):
    root, files, old = stack["root"], stack["files"], stack["old"]
    out_profile = root / "measured.toml"
    rc = main(["check-alignment", *stack["photos"], "--result", str(files.result), "--camera",
               str(root / "camera.json"), "--out", str(root / "check"),
               "--update-profile", str(out_profile)])
    text = capsys.readouterr().out
    assert rc == 0, text
    new = load_profile(out_profile)  # the strict loader reads it back
    # every other field kept
    for key in ("name", "printer", "media", "dpi", "mirror", "double_print", "psf"):
        assert getattr(new, key) == getattr(old, key), key
    assert new.calibrated and "photos of the assembled stack" in new.description
    assert old.description in new.description
    data = json.loads((root / "check" / "alignment.json").read_text())
    resp = data["printer_response"]["channels"][0]
    lo = resp["requested_range"][0]
    assert lo < 0.45 and resp["pixels"] > 50000
    assert resp["log_log_slope"] == pytest.approx(GAMMA, abs=0.04)
    # the new curve is the printer's real one where the photos saw requests (within 0.01)
    g_old, g_new = old.tone_curves["gray"], new.tone_curves["gray"]
    v = np.asarray(g_old.value)
    seen = np.asarray(g_old.transmittance) >= lo
    t_true = stack["true"].tone_curves["gray"].transmittance_for(v[seen])
    err = np.abs(g_new.transmittance_for(v[seen]) - t_true)
    assert err.max() < 0.01, err
    # below the range it is extrapolated: the darkest within 15 % of the truth
    assert new.min_transmission == pytest.approx(old.min_transmission ** GAMMA, rel=0.15)
    assert resp["rms_after"] < 0.5 * resp["rms_before"]
    assert re.search(r"printed ≈ requested\^1\.(2[6-9]|3[0-4])", text), text
    assert re.search(r"0\.0500 +0\.0\d+ \(extrapolated\)", text), text
    assert f"wrote {out_profile}" in text


def test_printing_again_with_the_updated_profile_matches_the_simulation(stack, tmp_path):
    s = stack
    before = fit_response([shot(s, s["images"][0])], s["cam"], s["files"].layout, s["masks"],
                          TRUTH).channels[0]
    from calibration.response import updated_profile
    new_fit = fit_response([shot(s, s["images"][k], k, f"p{k}") for k in range(2)], s["cam"],
                           s["files"].layout, s["masks"], TRUTH)
    new = updated_profile(s["old"], new_fit, source="test")
    new.save(tmp_path / "new.toml")
    again = write_printed_stack(tmp_path / "again", s["masks"], (30.0, 40.0), 6.0,
                                px_per_mm=PPM, profile=str(tmp_path / "new.toml"))
    # the same printer (its true response) prints the PDF made with the new profile
    printed = rasterise_mask_pdf(again.pdf, again.sidecar, PPM, s["true"])
    rng = np.random.default_rng(11)
    img = stack_photo(again.layout, printed, s["cam"], s["poses"][0], TRUTH, rng)
    s2 = dict(s, files=again)
    reprint = shot(s2, img)
    old_print = shot(s, s["images"][0])
    assert reprint.comparison.psnr_db > old_print.comparison.psnr_db + 2.0, (
        reprint.comparison.psnr_db, old_print.comparison.psnr_db)
    after = fit_response([reprint], s["cam"], again.layout, s["masks"], TRUTH).channels[0]
    # the new print does what was asked: the measured response is the identity
    assert after.slope == pytest.approx(1.0, abs=0.04)
    assert np.max(np.abs(np.asarray(after.printed) - np.asarray(after.knots))) < 0.015
    assert after.rms_before < 0.5 * before.rms_before


def test_over_exposed_photos_are_refused(stack):
    s = stack
    rng = np.random.default_rng(5)
    printed = rasterise_mask_pdf(s["files"].pdf, s["files"].sidecar, PPM, s["true"])
    img = stack_photo(s["files"].layout, printed, s["cam"], s["poses"][0], TRUTH, rng,
                      exposure=6.0)
    with pytest.raises(CalibrationError, match=r"clipped at the top code value \(over-exposed"):
        fit_response([shot(s, img)], s["cam"], s["files"].layout, s["masks"], TRUTH)


def test_too_few_display_pixels_are_refused(stack):
    s = stack
    one = shot(s, s["images"][0])
    small = np.zeros_like(one.comparison.region)
    ys, xs = np.nonzero(one.comparison.region)
    cy, cx = int(np.median(ys)), int(np.median(xs))
    small[cy:cy + 30, cx:cx + 30] = True
    tiny = replace(one, comparison=replace(one.comparison, region=small))
    with pytest.raises(CalibrationError, match=r"only \d+ usable display pixels in 1 photo"):
        fit_response([tiny], s["cam"], s["files"].layout, s["masks"], TRUTH)
    with pytest.raises(CalibrationError, match="no registered photo"):
        fit_response([], s["cam"], s["files"].layout, s["masks"], TRUTH)


def test_masks_without_contrast_are_refused(stack, tmp_path):
    s = stack
    flat = np.full_like(s["masks"], 0.6)
    files = write_printed_stack(tmp_path, flat, (30.0, 40.0), 6.0, px_per_mm=PPM)
    printed = rasterise_mask_pdf(files.pdf, files.sidecar, PPM, s["true"])
    img = stack_photo(files.layout, printed, s["cam"], s["poses"][0], TRUTH,
                      np.random.default_rng(2))
    lin = decode(img)
    cmp_ = compare_with_simulation(lin, s["cam"], s["poses"][0], files.layout, flat, TRUTH)
    one = StackPhoto("flat", lin, saturated_pixels(img), s["poses"][0], cmp_)
    with pytest.raises(CalibrationError, match="without dynamic range"):
        fit_response([one], s["cam"], files.layout, flat, TRUTH)


def test_update_profile_option_errors(stack, tmp_path, capsys):
    root, files = stack["root"], stack["files"]
    base = ["check-alignment", stack["photos"][0], "--result", str(files.result), "--camera",
            str(root / "camera.json")]
    rc = main([*base, "--out", str(tmp_path / "a"), "--update-profile", str(tmp_path / "p.json")])
    assert rc == 2 and "printer profiles are TOML files; name it p.toml" in capsys.readouterr().err
    rc = main([*base, "--out", str(tmp_path / "b"), "--no-compare", "--update-profile",
               str(tmp_path / "p.toml")])
    assert rc == 2 and "drop --no-compare" in capsys.readouterr().err
    other = stack["old"].with_changes(dpi=1200.0)
    other.save(tmp_path / "other.toml")
    rc = main([*base, "--out", str(tmp_path / "c"), "--update-profile", str(tmp_path / "p.toml"),
               "--printer", str(tmp_path / "other.toml")])
    err = capsys.readouterr().err
    assert rc == 1 and "dpi = 1200.0, but" in err and "was printed with dpi = 600.0" in err
    rc = main([*base, "--out", str(tmp_path / "d"), "--printer", "generic-inkjet"])
    assert rc == 2 and "only used with --update-profile" in capsys.readouterr().err
    assert not (tmp_path / "p.toml").exists()


def test_colour_stack_gives_each_channel_its_response(tmp_path):
    rng = np.random.default_rng(8)
    masks = smooth_masks(3, 60, 80, rng, channels=3)
    files = write_printed_stack(tmp_path, masks, (30.0, 40.0), 6.0, px_per_mm=PPM)
    old = load_profile("generic-inkjet")  # gray only: the PDF printed every channel with it
    g = old.tone_curves["gray"]
    gammas = {"red": 1.15, "green": 1.3, "blue": 1.45}
    curves = {"gray": g, **{c: ToneCurve(g.value, tuple(np.asarray(g.transmittance) ** k))
                            for c, k in gammas.items()}}
    true = old.with_changes(tone_curves=curves, min_transmission=0.05)
    printed = rasterise_mask_pdf(files.pdf, files.sidecar, PPM, true)
    cam = synthetic_camera(960, 720, 1950.0)
    pose = orbit_poses(files.layout, 260.0, [(0.0, 0.0)])[0]
    img = stack_photo(files.layout, printed, cam, pose, TRUTH, rng)
    lin = decode(img)
    cmp_ = compare_with_simulation(lin, cam, pose, files.layout, masks, TRUTH)
    fit = fit_response([StackPhoto("rgb", lin, saturated_pixels(img), pose, cmp_)], cam,
                       files.layout, masks, TRUTH)
    assert [c.channel for c in fit.channels] == ["red", "green", "blue"]
    for c in fit.channels:
        assert c.slope == pytest.approx(gammas[c.channel], abs=0.03), c.channel
    from calibration.response import updated_profile
    new = updated_profile(old, fit, source="test", when="2026-01-01T00:00:00")
    assert new.has_rgb and new.created == "2026-01-01T00:00:00"
    for c, k in gammas.items():
        t = new.tone_curves[c].transmittance_for(np.array([0.8]))[0]
        assert t == pytest.approx(g.transmittance_for(np.array([0.8]))[0] ** k, abs=0.015), c
    # a grey photo of the colour stack cannot separate the channels
    grey = StackPhoto("grey", lin.mean(axis=2, keepdims=True), saturated_pixels(img), pose,
                      cmp_)
    with pytest.raises(CalibrationError, match="grey photo of a colour stack"):
        fit_response([grey], cam, files.layout, masks, TRUTH)


def test_cli_refuses_the_profile_but_keeps_the_alignment(stack, tmp_path, capsys):
    s = stack
    printed = rasterise_mask_pdf(s["files"].pdf, s["files"].sidecar, PPM, s["true"])
    img = stack_photo(s["files"].layout, printed, s["cam"], s["poses"][0], TRUTH,
                      np.random.default_rng(6), exposure=6.0)
    write_photo(tmp_path / "bright.png", img)
    out = tmp_path / "check"
    rc = main(["check-alignment", str(tmp_path / "bright.png"), "--result",
               str(s["files"].result), "--camera", str(s["root"] / "camera.json"), "--out",
               str(out), "--update-profile", str(tmp_path / "new.toml")])
    err = capsys.readouterr().err
    assert rc == 1 and "--update-profile: no profile written" in err and "over-exposed" in err
    assert "Traceback" not in err
    assert not (tmp_path / "new.toml").exists()
    data = json.loads((out / "alignment.json").read_text())
    assert "over-exposed" in data["printer_response"]["error"]
    assert data["sheets"]
