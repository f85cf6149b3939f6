"""The closed loop's round trip through the real commands (issue 18, acceptance): masks →
``layered3d pdf`` → photos of the misplaced stack as printed (rasterised from the PDF) →
``layered3d check-alignment`` → ``optimize --fixed --from --poses alignment.json`` →
``simulate --poses``, against the same re-solve with the true poses.

A small scene (3 layers of 32 × 32 px, 8 iterations) and two photos of layers 1–2 mounted (layer
3 not printed yet), so it runs in seconds; ``bench/bench_closedloop.py --round-trip`` runs the
sample scene of the acceptance.
"""

from __future__ import annotations

import json
import re

from calibration.geometry import Misalignment
from calibration.synthetic import ORBIT_VIEWS, photograph_printed_stack
from layered3d.cli import main

SMALL = ["--layers", "3", "--iterations", "8", "--resolution", "32", "32"]
#: layer 2 (sheet 1) +0.4 mm right, 0.25 mm up, 0.3° clockwise (the issue's case)
TRUTH = Misalignment(0.4, -0.25, 0.3, 0.0)


def _psnr(folder) -> float:
    return float(json.loads((folder / "simulate.json").read_text())["psnr_as_printed_db"])


def test_poses_measured_from_photos_resolve_as_well_as_the_true_ones(tmp_path, capsys):
    design, prints = tmp_path / "design", tmp_path / "prints"
    assert main(["optimize", "sample:perspective-grey", *SMALL, "--out", str(design), "-q"]) == 0
    assert main(["pdf", str(design), "--out", str(prints / "masks.pdf")]) == 0
    sidecar = prints / "masks.fiducials.json"
    shots = photograph_printed_stack(tmp_path / "photos", prints / "masks.pdf", sidecar,
                                     {1: TRUTH}, mounted=(0, 1), views=ORBIT_VIEWS[:2])
    check = tmp_path / "check"
    assert main(["check-alignment", *map(str, shots.photos), "--result", str(design),
                 "--camera", str(shots.camera), "--fiducials", str(sidecar),
                 "--out", str(check)]) == 0
    said = capsys.readouterr().out
    assert re.search(r"layer 2: move 0\.4\d mm left, move 0\.2\d mm down, rotate 0\.3\d° "
                     r"counter-clockwise", said)
    report = json.loads((check / "alignment.json").read_text())
    # the photos show two sheets; the simulation they are compared with shows the same two
    assert "found in no photo" in said and report["compared_sheets"] == [0, 1]
    assert min(c["psnr_db"] for c in report["comparison"]) > 30.0, report["comparison"]
    sheets = {s["sheet"]: s for s in report["sheets"]}
    assert sheets[2]["status"] == "not found" and sheets[2]["misalignment"] is None
    got = sheets[1]["misalignment"]
    assert abs(got["dx_mm"] - 0.4) <= 0.01 and abs(got["dy_mm"] + 0.25) <= 0.01
    assert abs(got["rotation_deg"] - 0.3) <= 0.01 and abs(got["scale_pct"]) <= 0.02

    true = tmp_path / "true.json"
    true.write_text(json.dumps({"sheets": [{"sheet": 1, "misalignment": {
        "dx_mm": TRUTH.dx_mm, "dy_mm": TRUTH.dy_mm, "rotation_deg": TRUTH.rotation_deg,
        "scale_pct": 100 * TRUTH.scale}}]}))
    psnr = {}
    for name, poses in (("measured", check / "alignment.json"), ("true", true)):
        out = tmp_path / f"re_{name}"
        assert main(["optimize", "sample:perspective-grey", *SMALL, "--fixed", "1,2", "--from",
                     str(design), "--poses", str(poses), "--out", str(out), "-q"]) == 0
        # both judged on the stack as it really is: the true poses
        assert main(["simulate", str(out), "--poses", str(true), "--out",
                     str(tmp_path / f"sim_{name}"), "-q"]) == 0
        psnr[name] = _psnr(tmp_path / f"sim_{name}")
    # the true-pose re-solve's record: the design on its own stack and as assembled
    loop = json.loads((tmp_path / "re_true" / "metrics.json").read_text())["closed_loop"]
    assembled, designed = loop["psnr_assembled_db"], loop["psnr_design_db"]
    assert designed - assembled > 0.1  # the misplacement costs something to recover
    assert abs(psnr["measured"] - psnr["true"]) <= 0.2  # the acceptance
    # and the measured poses recover (nearly) all that the true ones do
    assert psnr["measured"] - assembled >= 0.9 * (psnr["true"] - assembled) > 0

    # the same alignment.json for another stack: refused in one line, naming the cause
    for extra, message in ((["--layers", "4"], "measured on a stack of 3 layers but the display "
                                               "has 4: a pose file of another stack"),
                           (["--layer-size", "50"], "measured on 60 × 60 mm layers")):
        argv = ["optimize", "sample:perspective-grey", *SMALL, *extra]
        assert main([*argv, "--poses", str(check / "alignment.json"), "--out",
                     str(tmp_path / "other")]) == 1
        err = capsys.readouterr().err
        assert message in err and "Traceback" not in err and len(err.splitlines()) == 1, err
