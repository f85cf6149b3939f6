"""Camera intrinsics from rendered ChArUco photos; the EXIF fallback; camera.json (part 1)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from PIL import Image

from calibration.camera import camera_from_exif, load_camera, pinhole
from calibration.charuco import BoardSpec, board_texture, calibrate_camera, load_board
from calibration.errors import CalibrationError, CameraModelError
from calibration.geometry import Pose
from calibration.render import camera_effects, render_view
from layered3d.cli import main

SPEC = BoardSpec(9, 6, 20.0, 14.0)
#: (camera position relative to the board centre in mm, roll in degrees)
VIEWS = [((0, 0, 330), 0), ((140, 0, 300), 5), ((-130, 40, 300), -4), ((0, -130, 300), 3),
         ((90, 110, 290), 10), ((-80, -90, 310), -8)]


def _photos(cam, rng, spec=SPEC):
    tex = board_texture(spec, 6.0)
    centre = np.array([spec.size_mm[0] / 2, spec.size_mm[1] / 2, 0.0])
    out = []
    for k, (pos, roll) in enumerate(VIEWS):
        pose = Pose.looking_at(centre + np.array(pos, float), centre, roll)
        lin = render_view(cam, pose, [tex], supersample=2)
        out.append((f"board{k}.png", camera_effects(lin, rng, vignetting=0.15)))
    return out


def test_charuco_photos_recover_the_intrinsics(rng):
    truth = pinhole(1500.0, (960, 720))
    run = calibrate_camera(_photos(truth, rng), SPEC)
    k = run.camera.matrix
    assert k[0, 0] == pytest.approx(1500.0, rel=0.01) and k[1, 1] == pytest.approx(1500, rel=0.01)
    assert k[0, 2] == pytest.approx(479.5, abs=5) and k[1, 2] == pytest.approx(359.5, abs=5)
    assert run.camera.rms_px < 0.5 and len(run.used) == 6
    assert not run.camera.approximate


def test_wrong_board_description_says_so(rng):
    truth = pinhole(1500.0, (960, 720))
    photos = _photos(truth, rng)[:3]
    with pytest.raises(CalibrationError, match=r"board was found in 0 photo.*--board"):
        calibrate_camera(photos, BoardSpec(9, 6, 20.0, 14.0, "DICT_4X4_250"))


def test_camera_calibrate_and_board_commands(tmp_path, rng, capsys):
    assert main(["charuco-board", "--out", str(tmp_path / "board.pdf"), "--squares", "9", "6",
                 "--square-mm", "20", "--marker-mm", "14"]) == 0
    assert (tmp_path / "board.pdf").read_bytes()[:5] == b"%PDF-"
    spec = load_board(tmp_path / "board.json")
    assert spec == SPEC
    truth = pinhole(1500.0, (960, 720))
    paths = []
    for name, img in _photos(truth, rng):
        Image.fromarray(img[..., 0]).save(tmp_path / name)
        paths.append(str(tmp_path / name))
    out = tmp_path / "camera.json"
    assert main(["camera-calibrate", *paths, "--board", str(tmp_path / "board.json"),
                 "--out", str(out)]) == 0
    cam = load_camera(out)
    assert cam.matrix[0, 0] == pytest.approx(1500, rel=0.01) and cam.image_size == (960, 720)
    assert "rms" in capsys.readouterr().out
    data = json.loads(out.read_text())
    assert data["format"] == "layered3d-camera" and data["approximate"] is False


def test_exif_fallback_is_flagged_approximate(tmp_path):
    img = Image.new("L", (4000, 3000), 128)
    exif = Image.Exif()
    ifd = exif.get_ifd(0x8769)
    ifd[0x920A] = 24.0  # FocalLength mm
    ifd[0xA20E] = 4000 / 23.5 * 25.4  # FocalPlaneXResolution (px per inch)
    ifd[0xA210] = 2
    img.save(tmp_path / "p.jpg", exif=exif)
    cam = camera_from_exif(tmp_path / "p.jpg")
    assert cam.approximate and "approximate" in cam.note
    assert cam.focal_px == pytest.approx(24.0 * 4000 / 23.5, rel=1e-3)
    Image.new("L", (400, 300), 128).save(tmp_path / "bare.png")
    with pytest.raises(CameraModelError, match="EXIF has no focal length"):
        camera_from_exif(tmp_path / "bare.png")
    cam = camera_from_exif(tmp_path / "bare.png", focal_mm=50.0, sensor_width_mm=36.0)
    assert cam.focal_px == pytest.approx(50 * 400 / 36)


def test_camera_json_round_trip_and_bad_files(tmp_path):
    cam = pinhole(1000.0, (640, 480), source="x")
    cam.save(tmp_path / "c.json")
    back = load_camera(tmp_path / "c.json")
    np.testing.assert_allclose(back.matrix, cam.matrix)
    (tmp_path / "bad.json").write_text(json.dumps({"format": "layered3d-camera", "extra": 1}))
    with pytest.raises(CameraModelError, match="unknown key"):
        load_camera(tmp_path / "bad.json")
