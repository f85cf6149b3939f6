"""Alignment check through refracting spacers (issue 9, part 3; issue 13, part 4).

The stack of the thesis build: sheets between glass plates, 4 mm of glass (n = 1.52) between
consecutive layers and a 2 mm glass cover. Fiducials are predicted through the exact Snell
trace (:class:`calibration.geometry.Slabs`), the synthetic photos are rendered through it (each
pixel's ray traced forward), and the same photos read with the air model show the parallax
error that ignoring the glass makes. The photos show every sheet as printed (rasterised from
the mask PDF: labels, crosses and scale bar included). Read through the wrong stack (air instead
of glass) several photos cannot be fitted: the check says so and names the likely cause instead
of reporting a false scale.
"""

from __future__ import annotations

import json
import math
import re
from dataclasses import replace

import cv2
import numpy as np
import pytest

from calibration.alignment import check_alignment
from calibration.camera import CameraModel
from calibration.compare import compare_with_simulation
from calibration.errors import FiducialError
from calibration.geometry import Misalignment, Pose, Slabs, predict_fiducials
from calibration.photo import decode, write_photo
from calibration.render import PlaneTexture, render_view
from calibration.stack_layout import parse_layout
from calibration.synthetic import (
    orbit_poses,
    smooth_masks,
    stack_photo,
    synthetic_camera,
    write_printed_stack,
)
from layered3d.cli import main
from optimize.stack import Slab, Stack

N_GLASS = 1.52
#: the thesis build: 4 mm of glass between layers, a 2 mm glass cover (and a back plate)
THESIS = Stack.uniform(4, 4.0, "glass", cover=Slab(2.0, N_GLASS), back=Slab(2.0, N_GLASS))
TRUE = {2: Misalignment(0.30, 0.0, 0.20, 0.0)}
#: (horizontal, vertical) camera angles: frontal, 20° oblique, and off both axes
VIEWS = [(0.0, 0.0), (20.0, 0.0), (-8.0, 10.0)]


def _camera_with_distortion() -> CameraModel:
    cam = synthetic_camera()
    return replace(cam, distortion=np.array([-0.12, 0.05, 0.001, -0.0005, 0.01]))


def _snell_trace(centre: np.ndarray, direction: np.ndarray, slabs: Slabs,
                 z_sheet: float) -> np.ndarray:
    """Independent forward trace: vector Snell's law at every interface, down to ``z_sheet``."""
    def index_at(z: float) -> float:
        inside = (slabs.z_low < z) & (z < slabs.z_high)
        return float(slabs.index[inside][0]) if inside.any() else 1.0

    p = np.asarray(centre, np.float64).copy()
    d = np.asarray(direction, np.float64) / np.linalg.norm(direction)
    surfaces = sorted({float(v) for v in np.concatenate([slabs.z_low, slabs.z_high])
                       if z_sheet < v < p[2]}, reverse=True)
    n_here = 1.0
    normal = np.array([0.0, 0.0, 1.0])
    for zs in surfaces:
        p = p + d * (zs - p[2]) / d[2]
        n_next = index_at(zs - 1e-9)
        eta = n_here / n_next
        cos_i = -d[2]
        sin2_t = eta * eta * (1.0 - cos_i * cos_i)
        assert sin2_t < 1.0  # from air into glass: never total internal reflection
        d = eta * d + (eta * cos_i - math.sqrt(1.0 - sin2_t)) * normal
        n_here = n_next
    return p + d * (z_sheet - p[2]) / d[2]


def _stacks() -> list[Stack]:
    mixed = Stack((Slab(4.0, N_GLASS), Slab(3.0, 1.0), Slab(4.0, "pmma")), cover=Slab(1.5, 1.49))
    return [THESIS, mixed]


@pytest.mark.parametrize("stack", _stacks(), ids=["thesis-glass", "mixed"])
def test_prediction_lands_on_the_forward_traced_pixel(stack):
    cam = _camera_with_distortion()
    depths = stack.layer_depths()
    slabs = Slabs.from_stack(stack, depths)
    rng = np.random.default_rng(5)
    poses = [Pose.looking_at(np.array([24.0, 18.0, 300.0]), np.array([24.0, 18.0, 0.0])),
             Pose.looking_at(np.array([24 + 300 * math.sin(math.radians(40)), 18.0,
                                       300 * math.cos(math.radians(40))]),
                             np.array([24.0, 18.0, 0.0]), roll_deg=7.0),
             Pose.looking_at(np.array([-80.0, 120.0, 260.0]), np.array([24.0, 18.0, 0.0]))]
    worst = 0.0
    for pose in poses:
        r = pose.rotation
        centre = pose.centre_stack()
        for z in depths:
            # pixel rays spread over the image, in the camera frame, then to the stack frame
            rays = np.column_stack([rng.uniform(-0.2, 0.2, 12), rng.uniform(-0.15, 0.15, 12),
                                    np.ones(12)])
            world = rays @ r  # R^T applied to each row
            hits = np.array([_snell_trace(centre, np.array([w[0], w[1], -w[2]]), slabs, z)
                             for w in world])
            assert np.allclose(hits[:, 2], z)
            pred = predict_fiducials(cam, pose, hits[:, :2], z, refraction=slabs)
            # the pixel of each ray: any point on it in air, projected with the distortion
            on_ray = -r.T @ np.ravel(pose.tvec) + 50.0 * world
            target = cv2.projectPoints(on_ray, np.ravel(pose.rvec), np.ravel(pose.tvec),
                                       cam.matrix, cam.distortion)[0].reshape(-1, 2)
            worst = max(worst, float(np.max(np.abs(pred - target))))
    assert worst < 1e-6, worst


@pytest.mark.parametrize("n", [1.33, N_GLASS, 1.9])
def test_lateral_shift_in_one_slab_is_d_tan_asin_sin_over_n(n):
    d_mm, front, height = 4.0, 2.0, 280.0
    slabs = Slabs(np.array([front - d_mm]), np.array([front]), np.array([n]))
    for deg in (0.0, 1.0, 10.0, 25.0, 40.0, 60.0, 85.0):
        theta = math.radians(deg)
        camera = np.array([-height * math.tan(theta), 3.0, front + height])
        shift = d_mm * math.tan(math.asin(math.sin(theta) / n))  # the analytic lateral shift
        point = np.array([[shift, 3.0]])  # where the ray entering at (0, 3) meets the bottom
        entry = slabs.entry_points(camera, point, front - d_mm)
        assert np.abs(entry - [[0.0, 3.0]]).max() < 1e-9, (deg, entry)
        # and the forward trace covers camera -> bottom with the same lateral travel
        travel = slabs.lateral_travel(np.array(math.tan(theta)), front - d_mm, camera[2])
        assert travel == pytest.approx(height * math.tan(theta) + shift, abs=1e-9)
        # entering from air the ray stays finite however steep: no total internal reflection
        assert math.sin(theta) / n < 1.0


def test_no_stack_or_all_air_predicts_exactly_as_before():
    cam = _camera_with_distortion()
    pose = Pose.looking_at(np.array([100.0, -30.0, 300.0]), np.array([24.0, 18.0, 0.0]))
    pts = np.array([[0.0, 0.0], [48.0, 36.0], [10.0, 30.0]])
    mis = Misalignment(0.2, -0.1, 0.3, 0.001)
    base = predict_fiducials(cam, pose, pts, -6.0, mis, np.array([24.0, 18.0]))
    air = Slabs.from_stack(Stack.uniform(4, 4.0, "air", cover=Slab(2.0)), (-6, -2, 2, 6))
    assert air is None  # an all-air stack has no refracting slabs
    forced = Slabs(np.array([-6.0]), np.array([8.0]), np.array([1.0]))
    for refraction in (None, forced):
        got = predict_fiducials(cam, pose, pts, -6.0, mis, np.array([24.0, 18.0]), refraction)
        assert np.array_equal(got, base)
    # glass moves the same points toward the camera's axis (they appear shallower)
    glass = Slabs.from_stack(THESIS, THESIS.layer_depths())
    bent = predict_fiducials(cam, pose, pts, -6.0, mis, np.array([24.0, 18.0]), glass)
    assert np.abs(bent - base).max() > 5.0


def test_refracting_renderer_matches_the_homography_renderer_in_air():
    cam = synthetic_camera(320, 240, 700.0)
    pose = Pose.looking_at(np.array([60.0, 10.0, 250.0]), np.array([20.0, 15.0, 0.0]))
    rng = np.random.default_rng(2)
    img = smooth_masks(1, 60, 80, rng)[0]
    planes = [PlaneTexture(img, (0.0, 0.0), 2.0, z, Misalignment(0.4, -0.2, 0.5, 0.002),
                           (20.0, 15.0)) for z in (-6.0, 6.0)]
    straight = render_view(cam, pose, planes)
    # index 1 + 1e-12 is not air for the renderer: every ray goes through the forward trace
    nearly_air = Slabs(np.array([-6.0]), np.array([8.0]), np.array([1.0 + 1e-12]))
    traced = render_view(cam, pose, planes, refraction=nearly_air)
    assert np.abs(traced - straight).max() < 1e-4  # measured 4e-6
    glass = render_view(cam, pose, planes, refraction=Slabs.from_stack(
        THESIS, THESIS.layer_depths()))
    assert np.abs(glass - straight).max() > 0.1


class GlassStack:
    """A 4-layer stack between glass plates, with its PDF, sidecar, sheets as printed, camera
    and photos."""

    def __init__(self, root):
        rng = np.random.default_rng(11)
        self.root = root
        self.masks = smooth_masks(4, 72, 96, rng)
        files = write_printed_stack(root, self.masks, (36.0, 48.0), THESIS.thickness_mm,
                                    stack=THESIS)
        self.result, self.sidecar, self.printed = files.result, files.sidecar, files.printed
        self.layout = files.layout
        self.air = self.layout.with_stack(None)
        self.camera = synthetic_camera()
        self.poses = orbit_poses(self.layout, 300.0, VIEWS)
        self.aligned = [(f"aligned{k}.png", stack_photo(self.layout, self.printed, self.camera,
                                                        p, None, rng))
                        for k, p in enumerate(self.poses[:2])]
        self.shifted = [(f"shifted{k}.png", stack_photo(self.layout, self.printed, self.camera,
                                                        p, TRUE, rng))
                        for k, p in enumerate(self.poses)]
        self._joint = None

    def joint(self):
        """``check_alignment`` of the three shifted photos through the glass (computed once)."""
        if self._joint is None:
            self._joint = check_alignment(self.shifted, self.camera, self.layout)
        return self._joint


@pytest.fixture(scope="module")
def glass(tmp_path_factory):
    return GlassStack(tmp_path_factory.mktemp("glass"))


def _errors(report, truth):
    return {s.sheet: s.misalignment.vector() - truth.get(s.sheet, Misalignment()).vector()
            for s in report.sheets if s.status in ("ok", "out of tolerance")}


def test_sidecar_records_the_stack(glass):
    data = json.loads(glass.sidecar.read_text())
    assert data["stack"]["cover"] == {"thickness_mm": 2.0, "index": N_GLASS}
    assert [g["thickness_mm"] for g in data["stack"]["gap"]] == [4.0, 4.0, 4.0]
    assert glass.layout.stack == THESIS
    slabs = glass.layout.refraction
    assert slabs.front_mm == pytest.approx(8.0) and np.all(slabs.index == N_GLASS)
    # an older sidecar, without the stack: air, as before
    old = {k: v for k, v in data.items() if k != "stack"}
    assert parse_layout(old).stack is None and parse_layout(old).refraction is None
    # a stack that does not fit the sheets' depths is refused, naming the gap
    wrong = dict(data, stack=Stack.uniform(4, 3.0, "glass").to_dict())
    with pytest.raises(FiducialError, match=r"stack gap 1 .* is 3 mm but the sheets lie 4 mm"):
        parse_layout(wrong, "wrong.json")
    with pytest.raises(FiducialError, match="holds 3 layers"):
        glass.layout.with_stack(Stack.uniform(3, 4.0, "glass"))


def test_aligned_stack_through_glass_reports_no_misalignment(glass):
    # each photo alone (frontal; 20° oblique) and both together: every offset <= 0.01 mm
    for photos in ([glass.aligned[0]], [glass.aligned[1]], glass.aligned):
        report = check_alignment(photos, glass.camera, glass.layout)
        errs = _errors(report, {})
        assert sorted(errs) == [1, 2, 3]
        # one photo: 0.003 / 0.0055 mm; both together 0.0034 mm (issue 13: <= 0.005 mm)
        limit = 0.005 if len(photos) > 1 else 0.01
        for e in errs.values():
            assert abs(e[0]) <= limit and abs(e[1]) <= limit, (photos[0][0], e)
            assert abs(e[2]) <= 0.02 and abs(100 * e[3]) <= 0.02, (photos[0][0], e)
        assert all(s.status in ("ok", "reference") for s in report.sheets)
        assert report.to_dict()["refraction"] is True


def test_known_misalignment_is_recovered_through_glass(glass):
    report = glass.joint()
    errs = _errors(report, TRUE)
    assert sorted(errs) == [1, 2, 3]
    for sheet, e in errs.items():  # issue 13's acceptance, on the sheets as printed
        assert abs(e[0]) <= 0.01 and abs(e[1]) <= 0.01, (sheet, e)
        assert abs(e[2]) <= 0.01 and abs(100 * e[3]) <= 0.02, (sheet, e)
    by = {s.sheet: s for s in report.sheets}
    assert re.search(r"move 0\.(29|30|31) mm left, rotate 0\.(19|20|21)° counter", by[2].advice)
    assert by[1].status == "ok" and by[3].status == "ok"
    # the poses are right too: the 20° camera sits 300 mm away at 20°
    c = report.fit.poses[1].centre_stack() - [*glass.layout.mask_centre_mm, 0.0]
    assert np.linalg.norm(c) == pytest.approx(300.0, abs=1.0)
    assert math.degrees(math.atan2(c[0], c[2])) == pytest.approx(20.0, abs=0.1)
    assert report.fit.rms_px < 1.0


def test_the_air_model_mistakes_the_glass_for_parallax(glass):
    # the 20° photo read without the glass: layer k + 1 (k gaps in front of the reference)
    # seems shifted by k · 4 mm · (tan θ - tan θ'), θ' the angle in the glass
    theta = math.radians(20.0)
    per_gap = 4.0 * (math.tan(theta) - math.tan(math.asin(math.sin(theta) / N_GLASS)))
    assert per_gap == pytest.approx(0.532, abs=0.001)
    for photos, truth in (([glass.aligned[1]], {}), ([glass.shifted[1]], TRUE)):
        naive = _errors(check_alignment(photos, glass.camera, glass.air), truth)
        for sheet in (1, 2, 3):
            assert naive[sheet][0] == pytest.approx(sheet * per_gap, rel=0.1), naive
        modelled = _errors(check_alignment(photos, glass.camera, glass.layout), truth)
        assert max(abs(e[0]) for e in modelled.values()) <= 0.01
    # straight on, the glass makes the layers look closer to the reference than their depths:
    # the air model reads that as a scale error, k · 4 mm · (1 - 1/n) over the distance
    one_view = check_alignment([glass.aligned[0]], glass.camera, glass.air)
    frontal = _errors(one_view, {})
    # from one viewpoint this cannot be told from a real scale error: the check says so
    assert one_view.quality.ok and any("a scale error seen from one viewpoint can also be a "
                                       "wrong stack" in n for n in one_view.notes)
    for sheet in (1, 2, 3):
        expected = -sheet * 4.0 * (1.0 - 1.0 / N_GLASS) / 300.0
        assert frontal[sheet][3] == pytest.approx(expected, rel=0.1), frontal
        assert np.hypot(frontal[sheet][0], frontal[sheet][1]) <= 0.01
    # over several viewpoints the air model cannot fit the corners at all: the check says so
    # (statuses "unreliable", a warning naming the glass) instead of reporting false offsets
    # and a false scale of about -1 %
    joint_air = check_alignment(glass.shifted, glass.camera, glass.air)
    joint_glass = glass.joint()
    assert joint_air.fit.rms_px > 10 * joint_glass.fit.rms_px
    assert not joint_air.quality.ok and joint_glass.quality.ok
    assert {s.status for s in joint_air.sheets if s.sheet != 0} == {"unreliable"}
    assert "spacers of index 1.52" in joint_air.warnings[0]
    false = [s.misalignment.vector() - TRUE.get(s.sheet, Misalignment()).vector()
             for s in joint_air.sheets if s.sheet != 0]
    assert max(abs(e[0]) for e in false) > 0.3 and max(abs(e[3]) for e in false) > 0.005


def test_simulation_is_rendered_through_the_glass(glass):
    img = glass.shifted[1][1]
    report = check_alignment([glass.shifted[1]], glass.camera, glass.layout)
    pose = report.fit.poses[0]
    c = compare_with_simulation(decode(img), glass.camera, pose, glass.layout, glass.masks,
                                report.fit.misalignment)
    assert c.ecc_used and c.psnr_db > 35.0 and c.ssim > 0.9, c.summary()
    flat = compare_with_simulation(decode(img), glass.camera, pose, glass.air, glass.masks,
                                   report.fit.misalignment)
    assert flat.psnr_db < c.psnr_db - 3.0, (flat.psnr_db, c.psnr_db)


def test_check_alignment_command_traces_through_the_sidecar_stack(glass, capsys):
    root = glass.root
    photo = root / "oblique.png"
    write_photo(photo, glass.aligned[1][1])
    glass.camera.save(root / "camera.json")
    common = [str(photo), "--result", str(glass.result), "--camera", str(root / "camera.json"),
              "--no-compare"]
    assert main(["check-alignment", *common, "--out", str(root / "glass")]) == 0
    text = capsys.readouterr().out
    assert "stack: 2 mm cover n 1.52, 3 gaps of 4 mm n 1.52 (from the sidecar)" in text
    data = json.loads((root / "glass" / "alignment.json").read_text())
    assert data["refraction"] is True and data["stack_source"] == "sidecar"
    assert all(abs(s["misalignment"]["dx_mm"]) <= 0.01 for s in data["sheets"]), data["sheets"]
    # --spacer-index air alone keeps the recorded cover and gap thicknesses but puts the gaps in
    # air: the parallax error of three 4 mm gaps modelled as air appears
    assert main(["check-alignment", *common, "--out", str(root / "air"), "--spacer-index",
                 "air"]) == 0
    assert "stack: 2 mm cover n 1.52, 3 gaps of 4 mm n 1 (from the recorded stack" in \
        capsys.readouterr().out
    data = json.loads((root / "air" / "alignment.json").read_text())
    assert data["stack_source"].startswith("recorded stack")
    assert data["sheets"][3]["misalignment"]["dx_mm"] > 1.4
    # --stack with every slab in air: no refraction at all
    flat = root / "flat.toml"
    flat.write_text("[[gap]]\nthickness_mm = 4.0\nindex = 'air'\n" * 3)
    assert main(["check-alignment", *common, "--out", str(root / "flat"), "--stack", str(flat)]) == 0
    data = json.loads((root / "flat" / "alignment.json").read_text())
    assert data["refraction"] is False and data["stack_source"] == "command line"
    assert data["sheets"][3]["misalignment"]["dx_mm"] > 1.4
    # a stack file that does not match the layer depths is one clear line
    bad = root / "bad.toml"
    bad.write_text("[[gap]]\nthickness_mm = 3.0\nindex = 'glass'\n" * 3)
    assert main(["check-alignment", *common, "--out", str(root / "bad"), "--stack",
                 str(bad)]) != 0
    assert "stack gap 1 (layer 1 to 2) is 3 mm but the sheets lie 4 mm apart" in \
        capsys.readouterr().err


def test_check_alignment_warns_when_the_assumed_stack_does_not_fit(glass, capsys):
    """Photos through the glass read with the gaps in air: the corners miss by pixels where the
    detection noise is a tenth of one, so no correction or scale error is reported; the warning
    names the glass as the likely cause (refitted with the spacers in glass, they fit)."""
    root = glass.root
    paths = []
    for name, img in glass.shifted[:2]:  # straight on and 20° to the side
        paths.append(str(root / name))
        write_photo(root / name, img)
    glass.camera.save(root / "camera.json")
    common = [*paths, "--result", str(glass.result), "--camera", str(root / "camera.json"),
              "--no-compare"]
    assert main(["check-alignment", *common, "--out", str(root / "wrong"), "--spacer-index",
                 "air"]) == 0
    text = capsys.readouterr().out
    first = text.splitlines()[1]
    assert first.startswith("warning: the stack model does not fit the photos: corner rms "), text
    assert re.search(r"corner rms 1\.[5-9]\d px against 0\.\d\d px of detection noise", first)
    assert "the photos fit spacers of index 1.52 to 0.0" in first and "--spacer-index" in first
    assert "too small" not in text and "too large" not in text and "move " not in text
    assert text.count("not reported (the model does not fit its markers") == 3  # 3 sheets
    data = json.loads((root / "wrong" / "alignment.json").read_text())
    assert data["fit_quality"]["ok"] is False and data["warnings"] == [first[len("warning: "):]]
    assert data["fit_quality"]["alternative"]["stack"] == "spacers of index 1.52"
    assert {s["status"] for s in data["sheets"][1:]} == {"unreliable"}
    # with the stack the sidecar records, the same photos fit to the noise: no warning
    assert main(["check-alignment", *common, "--out", str(root / "right")]) == 0
    text = capsys.readouterr().out
    assert "warning" not in text and re.search(r"layer 3: move 0\.(29|30|31) mm left", text)
    data = json.loads((root / "right" / "alignment.json").read_text())
    assert data["fit_quality"]["ok"] is True and data["warnings"] == []
    assert data["fit_quality"]["rms_px"] < 3 * data["fit_quality"]["noise_px"]
