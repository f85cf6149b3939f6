"""Printer calibration from rendered photos of a printed target (issue 7, part 4)."""

from __future__ import annotations

import numpy as np
import pytest

from calibration.camera import pinhole
from calibration.errors import CalibrationError
from calibration.geometry import Pose
from calibration.photo import write_photo
from calibration.printer_calibration import calibrate_printer
from calibration.synthetic import target_photos
from fab.profile import load_profile
from fab.target import write_target
from layered3d.cli import main

DPI = 150.0
PSF_SIGMA_PX = 2.0
CAMERA_BLUR_PX = 1.5


def true_curve(v):
    return 0.04 + 0.96 * np.asarray(v, float) ** 1.8


@pytest.fixture(scope="module")
def shot(tmp_path_factory):
    root = tmp_path_factory.mktemp("target")
    base = load_profile("generic-inkjet").with_changes(dpi=DPI)
    meta = write_target(base, root / "target.pdf")
    cam = pinhole(2250.0, (1250, 1680))
    c = np.array([105.0, 148.5, 0.0])
    pose = Pose.looking_at(c + np.array([20.0, -15.0, 400.0]), c, 1.0)
    tp, fp = target_photos(meta, lambda v: float(true_curve(v)), PSF_SIGMA_PX, cam, pose,
                           np.random.default_rng(5), blur_px=CAMERA_BLUR_PX)
    return root, base, meta, tp, fp


def test_tone_curve_and_psf_from_photos(shot):
    _, base, meta, tp, fp = shot
    r = calibrate_printer(tp, fp, meta, base, camera_blur_px=CAMERA_BLUR_PX)
    curve = r.profile.tone_curves["gray"]
    v = np.linspace(0, 1, 41)
    assert np.max(np.abs(curve.transmittance_for(v) - true_curve(v))) <= 0.02
    assert r.profile.min_transmission == pytest.approx(0.04, abs=0.02)
    assert r.profile.psf.model == "gaussian"
    assert r.profile.psf.sigma_px == pytest.approx(PSF_SIGMA_PX, rel=0.10)
    assert r.profile.calibrated and r.profile.dpi == DPI
    # ignoring the camera blur overestimates the ink spread
    r0 = calibrate_printer(tp, fp, meta, base, camera_blur_px=0.0)
    assert r0.profile.psf.sigma_px > 1.1 * PSF_SIGMA_PX


def test_printer_calibrate_command_writes_a_profile_fab_reads(shot, capsys):
    root, _, _, tp, fp = shot
    write_photo(root / "target.png", tp)
    write_photo(root / "flat.png", fp)
    out = root / "printer.toml"
    assert main(["printer-calibrate", str(root / "target.png"), "--flat", str(root / "flat.png"),
                 "--target", str(root / "target.target.json"), "--out", str(out),
                 "--camera-blur-px", str(CAMERA_BLUR_PX), "--name", "test-printer"]) == 0
    p = load_profile(out)
    assert p.name == "test-printer" and p.calibrated
    assert p.psf.sigma_px == pytest.approx(PSF_SIGMA_PX, rel=0.10)
    assert "ink spread sigma" in capsys.readouterr().out


def test_bad_photos_are_clear_errors(shot):
    _, base, meta, tp, fp = shot
    with pytest.raises(CalibrationError, match="flat-field photo is over-exposed"):
        calibrate_printer(tp, np.full_like(fp, 255), meta, base)
    with pytest.raises(CalibrationError, match="differ; take both from the same position"):
        calibrate_printer(tp[:-10], fp, meta, base)
    with pytest.raises(CalibrationError, match=r"found 0 of the target's 4 corner markers"):
        calibrate_printer(np.full_like(tp, 180), fp, meta, base)
    with pytest.raises(CalibrationError, match="not a target sidecar"):
        calibrate_printer(tp, fp, {"format": "x"}, base)
