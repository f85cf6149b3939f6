"""The closed loop through the real commands (issue 18): simulate --poses, optimize --fixed
--from --poses, the job file, and the errors a person at the bench can make."""

from __future__ import annotations

import json

import numpy as np
import pytest
from PIL import Image

from layered3d.cli import main
from optimize.resultdir import read_result
from tests.support import html_tables

SMALL = ["--layers", "3", "--iterations", "8", "--resolution", "32", "32"]
POSE = {"dx_mm": 0.4, "dy_mm": -0.25, "rotation_deg": 0.3, "scale_pct": 0.0}


@pytest.fixture(scope="module")
def design(tmp_path_factory):
    root = tmp_path_factory.mktemp("loop")
    out = root / "design"
    assert main(["optimize", "sample:perspective-grey", *SMALL, "--out", str(out), "-q"]) == 0
    poses = root / "poses.json"
    poses.write_text(json.dumps({"sheets": [{"sheet": 1, "misalignment": POSE}]}))
    return root, out, poses


def test_simulate_as_assembled_beside_the_design(design, capsys):
    root, out, poses = design
    sim = root / "sim"
    assert main(["simulate", str(out), "--poses", str(poses), "--out", str(sim)]) == 0
    s = json.loads((sim / "simulate.json").read_text())
    assert s["poses"]["layers"][1]["dx_mm"] == 0.4
    assert s["design_psnr_as_printed_db"] > s["psnr_as_printed_db"]
    assert s["loss_db"] == pytest.approx(s["design_psnr_as_printed_db"] - s["psnr_as_printed_db"])
    view = s["views"]["0,0"]
    assert view["loss_db"] == pytest.approx(view["design_psnr_as_printed_db"]
                                            - view["psnr_as_printed_db"], abs=2e-3)
    said = capsys.readouterr().out
    assert "lost" in said
    worst = max(s["views"], key=lambda name: s["views"][name]["loss_db"])
    assert f"most lost at view {worst} ({s['views'][worst]['loss_db']:.2f} dB)" in said

    tables, texts = html_tables((sim / "report.html").read_text())
    assert tables["psnr"] == [["as designed", f"{s['design_psnr_as_printed_db']:.2f} dB"],
                              ["as assembled", f"{s['psnr_as_printed_db']:.2f} dB"],
                              ["lost", f"{s['loss_db']:.2f} dB"]]
    assert tables["poses"][2][:5] == ["2", "+0.400", "-0.250", "+0.300", "+0.000"]
    head, *grid = tables["loss"]
    assert head == ["i \\ j", *map(str, range(7))] and len(grid) == 7
    for i, row in enumerate(grid):
        assert row[0] == str(i)
        assert row[1:] == [f"{s['views'][f'{i},{j}']['loss_db']:.2f}" for j in range(7)]
    assert texts["worst"][0].startswith(f"Most lost: view {worst}, ")
    with Image.open(sim / "loss_views.png") as plot:
        assert plot.size == (462, 396)
        assert len(np.unique(np.asarray(plot.convert("RGB")).reshape(-1, 3), axis=0)) > 20


def test_resolve_keeps_the_fixed_layers_and_records_the_stack(design, tmp_path):
    _root, out, poses = design
    res = tmp_path / "res"
    job = tmp_path / "job.toml"
    job.write_text(f'input = "sample:perspective-grey"\nlayers = 3\niterations = 8\n'
                   f'resolution = [32, 32]\nfixed = "1,2"\nfrom = "{out}"\nposes = "{poses}"\n'
                   f'out = "{res}"\n')
    assert main(["optimize", "--config", str(job), "-q"]) == 0
    before, after = read_result(out), read_result(res)
    assert np.array_equal(before.transmittance[:2], after.transmittance[:2])
    assert not np.array_equal(before.transmittance[2], after.transmittance[2])
    assert after.display.poses is not None and after.display.poses[1].dx_mm == 0.4
    metrics = json.loads((res / "metrics.json").read_text())
    assert metrics["closed_loop"]["fixed"] == [1, 2]
    recorded = json.loads((res / "result.json").read_text())["job"]["options"]
    assert recorded["fixed"] == "1,2" and recorded["poses"] == str(poses)


def test_report_of_a_resolve_shows_the_stack_as_built(design, tmp_path, capsys):
    _root, out, poses = design
    res = tmp_path / "res"
    assert main(["optimize", "sample:perspective-grey", *SMALL, "--fixed", "1,2", "--from",
                 str(out), "--poses", str(poses), "--out", str(res)]) == 0
    said = capsys.readouterr().out
    loop = json.loads((res / "metrics.json").read_text())["closed_loop"]
    # as designed: the design's own number; as assembled: simulate --poses's
    designed = json.loads((out / "metrics.json").read_text())["psnr_as_printed_db"]
    assert loop["psnr_design_db"] == pytest.approx(designed, abs=1e-3)
    assert main(["simulate", str(out), "--poses", str(poses), "--out", str(tmp_path / "s"),
                 "-q"]) == 0
    built = json.loads((tmp_path / "s" / "simulate.json").read_text())["psnr_as_printed_db"]
    assert loop["psnr_assembled_db"] == pytest.approx(built, abs=1e-3)
    resolved = json.loads((res / "metrics.json").read_text())["psnr_as_printed_db"]
    assert loop["psnr_resolved_db"] == pytest.approx(resolved, abs=1e-3)
    assert loop["recovery_pct"] == pytest.approx(
        100 * (resolved - built) / (designed - built), abs=0.5)
    assert (f"closed loop: {designed:.2f} dB as designed, {built:.2f} dB as assembled, "
            f"{resolved:.2f} dB re-solved, {loop['recovery_pct']:.0f} % of the loss recovered"
            in said)

    tables, texts = html_tables((res / "report.html").read_text())
    assert texts["fixed"] == [f"Layers 1, 2 kept as printed from {out}; the others solved "
                              "around them."]
    head, *rows = tables["poses"]
    assert head == ["layer", "x (mm, right)", "y (mm, down)", "rotation (°, clockwise)",
                    "scale (%)", "in this solve"]
    assert rows == [["1", "+0.000", "+0.000", "+0.000", "+0.000", "kept as printed"],
                    ["2", "+0.400", "-0.250", "+0.300", "+0.000", "kept as printed"],
                    ["3", "+0.000", "+0.000", "+0.000", "+0.000", "solved"]]
    psnr = {row[0]: row[1] for row in tables["closed-loop"]}
    assert psnr == {"as designed": f"{designed:.2f} dB", "as assembled": f"{built:.2f} dB",
                    "re-solved": f"{resolved:.2f} dB"}
    # the design's own report has no such section
    assert "closed-loop" not in html_tables((out / "report.html").read_text())[0]


@pytest.mark.parametrize("extra, message", [
    (["--fixed", "1,2,3"], "every layer is fixed"),
    (["--fixed", "1"], "--fixed and --from go together"),
    (["--fixed", "4", "--from", "DESIGN"], "outside 1–3"),
    (["--fixed", "1", "--from", "DESIGN", "--layers", "4"], "does not match"),
    (["--poses", "MISSING.json"], "no such file"),
])
def test_bad_closed_loop_options_name_the_cause(design, tmp_path, capsys, extra, message):
    _root, out, _poses = design
    extra = [str(out) if e == "DESIGN" else e for e in extra]
    if "--fixed" in extra and "1,2,3" in extra:
        extra += ["--from", str(out)]
    argv = ["optimize", "sample:perspective-grey", *SMALL, *extra, "--out", str(tmp_path / "o")]
    assert main(argv) != 0
    _one_line_error(capsys, message)


def _one_line_error(capsys, message: str) -> None:
    """The error is one line holding ``message`` (stage lines of the progress may precede it),
    and no traceback."""
    err = capsys.readouterr().err
    errors = [line for line in err.splitlines() if not line.startswith("  ")]
    assert len(errors) == 1 and message in errors[0], err
    assert "Traceback" not in err, err


#: Hand-written pose files a person at the bench can get wrong (the display: 3 layers of 60 mm).
BAD_POSES = [
    ({"sheet": 3, "misalignment": {"dx_mm": 0.1}},
     "gives a pose for layer 4 (sheet 3) but the display has 3 layers"),
    ({"sheet": 1, "misalignment": {"dx_mm": 8.0}},
     "moves a corner of the sheet 8 mm (13 % of the layer) off the display (60 × 60 mm)"),
    ({"sheet": 2, "misalignment": {"rotation_deg": 15.0}}, "off the display (60 × 60 mm)"),
    ({"sheet": 1, "misalignment": {"scale_pct": 40.0}}, "off the display (60 × 60 mm)"),
]


@pytest.mark.parametrize("command", ["simulate", "optimize"])
@pytest.mark.parametrize("sheet, message", BAD_POSES)
def test_bad_pose_files_are_one_clear_line(design, tmp_path, capsys, command, sheet, message):
    _root, out, _poses = design
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"sheets": [sheet]}))
    if command == "simulate":
        argv = ["simulate", str(out)]
    else:
        argv = ["optimize", "sample:perspective-grey", *SMALL, "--fixed", "1", "--from", str(out)]
    assert main([*argv, "--poses", str(bad), "--out", str(tmp_path / "o")]) == 1
    _one_line_error(capsys, f"layered3d {command}: error: --poses: {bad}: ")
    assert not (tmp_path / "o").exists()


def test_lsq_re_solves_around_fixed_layers(tmp_path):
    """lsq too: the free layers' columns only, against the target less the fixed layers'."""
    small = ["--layers", "3", "--grid", "3", "3", "--resolution", "20", "20"]
    design = tmp_path / "design"
    assert main(["optimize", "sample:perspective-grey", *small, "--iterations", "8",
                 "--out", str(design), "-q"]) == 0
    poses = tmp_path / "poses.json"
    poses.write_text(json.dumps({"sheets": [{"sheet": 1, "misalignment": POSE}]}))
    res = tmp_path / "lsq"
    assert main(["optimize", "sample:perspective-grey", *small, "--solver", "lsq", "--fixed",
                 "1,2", "--from", str(design), "--poses", str(poses), "--out", str(res),
                 "-q"]) == 0
    before, after = read_result(design), read_result(res)
    assert np.array_equal(before.transmittance[:2], after.transmittance[:2])
    loop = json.loads((res / "metrics.json").read_text())["closed_loop"]
    assert loop["fixed"] == [1, 2] and loop["psnr_resolved_db"] > loop["psnr_assembled_db"]


def test_a_tiled_re_solve_keeps_the_fixed_layers(design, tmp_path, capsys):
    """Tiles get their crop of the fixed layers; a rotated layer still needs an untiled solve."""
    root, out, _poses = design
    shifted = root / "shifted.json"
    shifted.write_text(json.dumps({"sheets": [{"sheet": 1, "misalignment": dict(
        POSE, rotation_deg=0.0, scale_pct=0.1)}]}))
    res = tmp_path / "tiled"
    argv = ["optimize", "sample:perspective-grey", *SMALL, "--fixed", "1,2", "--from", str(out),
            "--tile", "16"]
    assert main([*argv, "--poses", str(shifted), "--out", str(res), "-q"]) == 0
    before, after = read_result(out), read_result(res)
    assert np.array_equal(before.transmittance[:2], after.transmittance[:2])
    assert not np.array_equal(before.transmittance[2], after.transmittance[2])
    metrics = json.loads((res / "metrics.json").read_text())
    assert metrics["closed_loop"]["psnr_resolved_db"] > metrics["closed_loop"]["psnr_assembled_db"]
    assert len(metrics["tiles"]) > 1
    capsys.readouterr()
    assert main([*argv, "--poses", str(root / "poses.json"), "--out", str(tmp_path / "rot"),
                 "-q"]) != 0
    assert "rotated layer" in capsys.readouterr().err
