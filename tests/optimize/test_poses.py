"""Layers at their poses (issue 18): conventions against the calibration code, the pose file
loader, and the projectors (adjoints, matrix-free against explicit, the identity unchanged)."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from calibration.geometry import Misalignment, Pose
from calibration.render import PlaneTexture, render_view
from calibration.synthetic import synthetic_camera
from optimize.as_printed import PrintModel, simulate_as_printed
from optimize.display import Display
from optimize.lightfield import ObliqueGeometry, PerspectiveGeometry
from optimize.poses import LayerPose, PoseError, load_poses, parse_layers, sheet_positions
from optimize.projectors import make_projector
from optimize.stack import Stack

POSE = LayerPose(0.4, -0.25, 0.3, 0.002)


def test_pose_matches_misalignment_of_the_calibration():
    """A printed point ``p`` that check-alignment's Misalignment puts at ``X`` on the stack is
    what the model reads at ``X`` (centred mm): the same offset, rotation sense and scale."""
    rng = np.random.default_rng(1)
    centre = np.array([15.0, 10.0])  # (x, y) of the mask centre in the layer frame
    m = Misalignment(0.4, -0.25, 3.0, 0.01)
    printed = rng.uniform(0, 20, (50, 2))
    stack = m.apply(printed, centre)
    pose = LayerPose(m.dx_mm, m.dy_mm, m.rotation_deg, m.scale)
    x = (stack[:, 0] - centre[0])[:, None]
    y = (stack[:, 1] - centre[1])[:, None]
    oy, ox = sheet_positions([pose], y, x)
    np.testing.assert_allclose(ox[:, 0], printed[:, 0] - centre[0], atol=1e-12)
    np.testing.assert_allclose(oy[:, 0], printed[:, 1] - centre[1], atol=1e-12)


def _dots(rows: int, cols: int) -> np.ndarray:
    t = np.ones((1, rows, cols, 1), np.float32)
    for r, c in ((8, 10), (8, 48), (30, 20)):
        t[0, r:r + 4, c:c + 4] = 0.05
    return t


def _centroids(dark: np.ndarray) -> np.ndarray:
    """Darkness-weighted centroids ``(x, y)`` of the blobs of ``dark`` (> 0.3), in pixels."""
    n, labels = cv2.connectedComponents((dark > 0.3).astype(np.uint8))
    out = []
    for k in range(1, n):
        w = np.where(labels == k, dark, 0.0)
        ys, xs = np.mgrid[:dark.shape[0], :dark.shape[1]]
        out.append([(w * xs).sum() / w.sum(), (w * ys).sum() / w.sum()])
    return np.asarray(sorted(out, key=lambda p: (round(p[1] / 20), p[0])))


def test_model_views_match_synthetic_photos_of_a_misplaced_sheet():
    """calibration/render (the renderer of calibration/synthetic's photos) draws a sheet at a
    Misalignment; the model's view of the same sheet at the same LayerPose shows its dots at
    the same stack positions: dx right, dy down, rotation clockwise as the viewer sees it."""
    rows, cols, h, w = 40, 60, 20.0, 30.0
    mask = _dots(rows, cols)
    mis = Misalignment(0.8, 0.5, 4.0, 0.01)
    camera = synthetic_camera(640, 480, 2600.0)
    pose = Pose.looking_at(np.array([w / 2, h / 2, 300.0]), np.array([w / 2, h / 2, 0.0]))

    def photo(m: Misalignment | None) -> np.ndarray:
        plane = PlaneTexture(mask[0], (0.0, 0.0), cols / w, 0.0, m, (w / 2, h / 2))
        return 1.0 - render_view(camera, pose, [plane], supersample=4)[..., 0]

    aligned, moved = _centroids(photo(None)), _centroids(photo(mis))
    # the aligned photo's dots at their known layer-frame positions fix photo px -> stack mm
    known = np.array([[(c + 2) * w / cols, (r + 2) * h / rows]
                      for r, c in ((8, 10), (8, 48), (30, 20))])
    affine, _ = cv2.estimateAffine2D(aligned, known)
    photo_mm = moved @ affine[:, :2].T + affine[:, 2] - [w / 2, h / 2]
    display = Display(1, rows, cols, h, w, 1.0,
                      poses=(LayerPose(mis.dx_mm, mis.dy_mm, mis.rotation_deg, mis.scale),))
    view = simulate_as_printed(display, mask, PerspectiveGeometry(1.0, 1.0, 300.0), (1, 1),
                               (160, 240), PrintModel(view_samples=2)).data[0, 0, ..., 0]
    model_px = _centroids(1.0 - view)
    model_mm = (model_px + 0.5) * [w / 240, h / 160] - [w / 2, h / 2]
    np.testing.assert_allclose(model_mm, photo_mm, atol=0.04)
    # and the poses moved the dots (the test would pass on no shift otherwise)
    assert np.abs(photo_mm - (known - [w / 2, h / 2])).max() > 0.5


def _display(poses=None, stack=None) -> Display:
    return Display(3, 12, 16, 12.0, 16.0, 6.0, poses=poses, stack=stack)


POSES = (LayerPose(), LayerPose(0.3, -0.2, 3.0, 0.01), LayerPose(-0.1, 0.05, 0.0, -0.005))
UNROTATED = (LayerPose(), LayerPose(0.3, -0.2, 0.0, 0.01), LayerPose(-0.1, 0.05, 0.0, -0.005))
GEOMETRIES = [PerspectiveGeometry(8.0, 8.0, 200.0), ObliqueGeometry(10.0, 10.0)]


@pytest.mark.parametrize("geo", GEOMETRIES, ids=["perspective", "oblique"])
@pytest.mark.parametrize("poses", [POSES, UNROTATED], ids=["rotated", "shifted"])
@pytest.mark.parametrize("refraction", [None, "paraxial", "exact"])
@pytest.mark.parametrize("interp", ["bilinear", "nearest"])
def test_posed_projectors_are_adjoint_and_agree(geo, poses, refraction, interp):
    stack = None if refraction is None else Stack.uniform(3, 3.0, "glass")
    d = _display(poses, stack)
    rng = np.random.default_rng(3)
    mf = make_projector(geo, d, (3, 3), (12, 16), interp, dtype=np.float64,
                        refraction=refraction)
    ex = make_projector(geo, d, (3, 3), (12, 16), interp, kind="explicit", dtype=np.float64,
                        refraction=refraction)
    assert mf.model == ex.model == (refraction or "air")
    x = rng.random((3, 12, 16, 2))
    y = rng.random((3, 3, 12, 16, 2))
    fx = mf.forward(x)
    lhs, rhs = float(np.vdot(fx, y)), float(np.vdot(x, mf.adjoint(y)))
    assert abs(lhs - rhs) <= 1e-12 * abs(lhs)
    np.testing.assert_allclose(fx, ex.forward(x), atol=1e-6)
    np.testing.assert_allclose(mf.adjoint(y), ex.adjoint(y), atol=1e-5)
    # the poses change what the rays read (else the test could pass on poses ignored; nearest
    # weights may not move for offsets under half a pixel)
    plain = make_projector(geo, _display(None, stack), (3, 3), (12, 16), interp,
                           dtype=np.float64, refraction=refraction)
    if interp == "bilinear":
        assert np.abs(plain.forward(x) - fx).max() > 1e-3


def test_rotated_layer_uses_the_2d_path_and_shifts_stay_separable():
    geo = GEOMETRIES[0]
    assert type(make_projector(geo, _display(POSES), (3, 3), (12, 16))).__name__ == "ExactProjector"
    assert type(make_projector(geo, _display(UNROTATED), (3, 3), (12, 16))).__name__ == \
        "MatrixFreeProjector"
    with pytest.raises(ValueError, match="box weights"):
        make_projector(geo, _display(POSES), (3, 3), (12, 16), "box")


@pytest.mark.parametrize("geo", GEOMETRIES, ids=["perspective", "oblique"])
def test_zero_poses_are_bit_identical(geo):
    zero = tuple(LayerPose() for _ in range(3))
    d0, d1 = _display(), _display(zero)
    assert d1.poses is None and d1 == d0 and "poses" not in d1.to_dict()
    x = np.random.default_rng(0).random((3, 12, 16, 1)).astype(np.float32)
    a = make_projector(geo, d0, (3, 3), (12, 16)).forward(x)
    b = make_projector(geo, d1, (3, 3), (12, 16)).forward(x)
    assert np.array_equal(a, b)


def test_display_records_its_poses():
    d = _display(POSES)
    back = Display.from_dict(json.loads(json.dumps(d.to_dict())))
    assert back.poses == d.poses and back.rotated


# ---------------------------------------------------------------------------- pose files


def _write(tmp_path, data, name="poses.json"):
    p = tmp_path / name
    p.write_text(json.dumps(data) if isinstance(data, dict) else data)
    return p


def test_hand_written_pose_file(tmp_path):
    p = _write(tmp_path, {"sheets": [{"sheet": 1, "misalignment": POSE.to_dict()}]})
    got = load_poses(p, _display())
    assert got.poses[1] == POSE and got.poses[0].identity and got.measured == (1,)


def test_alignment_report_round_trip(tmp_path):
    """alignment.json as check-alignment writes it (report plus the command's keys)."""
    data = {"format": "layered3d-alignment", "version": 1, "reference_sheet": 0,
            "units": {}, "tolerance": {}, "camera": {}, "rms_px": 0.2, "fit_quality": None,
            "warnings": [], "stack": None, "refraction": False, "photos": [], "notes": [],
            "result": "r", "fiducials": "missing.json", "stack_source": "none",
            "comparison": [], "compared_sheets": [0, 1, 2],
            "printer_response": {"error": "over-exposed"},  # with --update-profile
            "display": {"layers": 3, "layer_size_mm": [12.0, 16.0]},
            "sheets": [{"sheet": k, "name": f"layer {k + 1}", "status": "ok",
                        "misalignment": m.to_dict(), "uncertainty": None, "photo_spread": None,
                        "markers_found": 4, "markers_total": 4, "correction": "x"}
                       for k, m in enumerate(POSES)]}
    assert load_poses(_write(tmp_path, data), _display()).poses == POSES
    other = dict(data, display={"layers": 3, "layer_size_mm": [12.0, 20.0]})
    with pytest.raises(PoseError, match="another stack"):
        load_poses(_write(tmp_path, other), _display())
    with pytest.raises(PoseError, match="another stack"):
        short = {k: v for k, v in data.items() if k != "display"}
        load_poses(_write(tmp_path, dict(short, sheets=data["sheets"][:2])), _display())
    unreliable = json.loads(json.dumps(data))
    unreliable["sheets"][2]["status"] = "unreliable"
    with pytest.raises(PoseError, match=r"layer 3 .*unreliable"):
        load_poses(_write(tmp_path, unreliable), _display())


@pytest.mark.parametrize("content, message", [
    ({"sheets": [{"sheet": 5, "misalignment": {}}]}, "layer 6 .*3 layers"),
    ({"sheets": [{"sheet": 1, "misalignment": {"dx_mm": 4.0}}]}, "layer 2's pose .*off the display"),
    ({"sheets": [{"sheet": 1, "misalignment": {"rotation_deg": 30}}]}, "off the display"),
    ({"sheets": [{"sheet": 1, "misalignment": {"dx_mm": "0.4"}}]}, "dx_mm' must be a number"),
    ({"sheets": [{"sheet": 1, "misalignment": {"dz_mm": 0.4}}]}, "unknown key 'sheets\\[0\\]"),
    ({"sheet": [{"sheet": 1, "misalignment": {}}]}, "unknown key"),
    ({"sheets": [{"sheet": 2, "name": "layer 2", "misalignment": {}}]}, "count from 0"),
    ({"sheets": [{"sheet": 1, "misalignment": {}}, {"sheet": 1, "misalignment": {}}]}, "twice"),
    ('{"sheets": [{"sheet": 1, "misalignment": {"dx_mm": NaN}}]}', "NaN"),
    ({"format": "layered3d-profile", "sheets": []}, "not a pose file"),
])
def test_bad_pose_files_name_the_cause(tmp_path, content, message):
    with pytest.raises(PoseError, match=message) as err:
        load_poses(_write(tmp_path, content), _display())
    assert "poses.json" in str(err.value)


def test_parse_layers():
    assert parse_layers("1,2", 5) == (0, 1)
    assert parse_layers("2-4", 5) == (1, 2, 3)
    for bad in ("0", "6", "a", "3-1"):
        with pytest.raises(ValueError, match="--fixed"):
            parse_layers(bad, 5)
