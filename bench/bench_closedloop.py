"""Closed loop (issue 18): recovery of the PSNR lost to misplaced sheets by re-solving the
layers not yet printed around the ones already mounted, as printed.

For 1, 2 and 3 misplaced layers (layer 2, then 3, then 4 misplaced against layer 1): the
original design is simulated as assembled (``simulate --poses``), then the misplaced layers
and layer 1 are kept as printed and the rest re-solved for the stack as it is (``optimize
--fixed --from --poses``). Recovery = (PSNR_resolved − PSNR_assembled) / (PSNR_design −
PSNR_assembled), every PSNR as printed against the input.

Run: ``python bench/bench_closedloop.py [--scene perspective-grey] [--iterations 50]
[--record]`` (about 2 minutes on 2 cores).

``--round-trip`` (the issue's second acceptance) measures the poses instead of giving them:
the design goes through ``layered3d pdf``, synthetic photos of the stack as printed (every sheet
rasterised from the PDF, only the layers mounted so far in the stack, misplaced as above; three
viewpoints, :func:`calibration.synthetic.photograph_printed_stack`) go through ``layered3d
check-alignment``, and its ``alignment.json`` drives ``optimize --fixed --from --poses``. The
same re-solve with the true poses is the reference; both are simulated with the true poses
(``simulate --poses``). Reported: the pose errors (measured − true) of the mounted sheets and
the PSNR of both re-solves (acceptance: within 0.2 dB). About 2 minutes on 2 cores.
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import os
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench.bench_core import machine  # noqa: E402
from calibration.geometry import Misalignment  # noqa: E402
from calibration.synthetic import photograph_printed_stack  # noqa: E402
from layered3d.cli import main as layered3d  # noqa: E402

#: Misplacements, in check-alignment's conventions (x right, y down, rotation clockwise):
#: layer 2 +0.4 mm right, 0.25 mm up, 0.3° clockwise (the issue's case), then layers 3 and 4.
MISPLACED = {1: {"dx_mm": 0.4, "dy_mm": -0.25, "rotation_deg": 0.3, "scale_pct": 0.0},
             2: {"dx_mm": -0.3, "dy_mm": 0.2, "rotation_deg": -0.2, "scale_pct": 0.1},
             3: {"dx_mm": 0.25, "dy_mm": 0.3, "rotation_deg": 0.25, "scale_pct": -0.1}}


def _run(argv: list[str]) -> None:
    if layered3d([*argv, "-q"]) != 0:
        raise SystemExit(f"layered3d {' '.join(argv)} failed")


def _psnr(folder: Path, key: str = "psnr_as_printed_db") -> float:
    return float(json.loads((folder / "simulate.json").read_text())[key])


def round_trip(base: Path, scene: str, common: list[str], k: int) -> dict:
    """One round trip with layers 2..k+1 misplaced (see the module docstring); ``base`` holds
    the design (``base/design``) and receives this case's files."""
    design = base / "design"
    case = base / f"trip{k}"
    truth = {n: MISPLACED[n] for n in range(1, k + 1)}
    true_file = case / "true.json"
    case.mkdir()
    true_file.write_text(json.dumps({"sheets": [{"sheet": n, "misalignment": m}
                                                for n, m in truth.items()]}))
    shots = photograph_printed_stack(
        case / "photos", design / "masks.pdf", design / "masks.fiducials.json",
        {n: Misalignment(m["dx_mm"], m["dy_mm"], m["rotation_deg"], m["scale_pct"] / 100)
         for n, m in truth.items()}, mounted=range(k + 1), seed=k)
    t = time.perf_counter()
    _run(["check-alignment", *map(str, shots.photos), "--result", str(design), "--camera",
          str(shots.camera), "--out", str(case / "check")])
    check_s = time.perf_counter() - t
    report = json.loads((case / "check" / "alignment.json").read_text())
    errors = {}
    for s in report["sheets"]:
        if s["sheet"] in truth:
            got, want = s["misalignment"], truth[s["sheet"]]
            errors[s["sheet"] + 1] = {key: round(got[key] - want[key], 4) for key in want}
    _run(["simulate", str(design), "--poses", str(true_file), "--out", str(case / "asbuilt")])
    psnr = {}
    for name, poses in (("true", true_file), ("measured", case / "check" / "alignment.json")):
        _run(["optimize", scene, *common, "--fixed", f"1-{k + 1}", "--from", str(design),
              "--poses", str(poses), "--out", str(case / f"re_{name}")])
        _run(["simulate", str(case / f"re_{name}"), "--poses", str(true_file), "--out",
              str(case / f"sim_{name}")])
        psnr[name] = _psnr(case / f"sim_{name}")
    assembled = _psnr(case / "asbuilt")
    return {"misplaced_layers": list(range(2, k + 2)), "fixed": f"1-{k + 1}",
            "pose_errors": errors,
            "psnr_design_db": round(_psnr(case / "asbuilt", "design_psnr_as_printed_db"), 3),
            "psnr_assembled_db": round(assembled, 3),
            "psnr_resolved_true_poses_db": round(psnr["true"], 3),
            "psnr_resolved_measured_poses_db": round(psnr["measured"], 3),
            "difference_db": round(psnr["measured"] - psnr["true"], 4),
            "check_alignment_wall_s": round(check_s, 1)}


def _round_trip_table(rows: list[dict]) -> str:
    head = ("| misplaced | fixed | design dB | assembled dB | re-solved, true poses dB | "
            "re-solved, measured poses dB | difference dB | largest pose error (x, y mm; "
            "rotation °; scale %) |\n|---|---|---|---|---|---|---|---|\n")
    body = []
    for r in rows:
        worst = {key: max(abs(e[key]) for e in r["pose_errors"].values())
                 for key in ("dx_mm", "dy_mm", "rotation_deg", "scale_pct")}
        body.append(f"| {', '.join(map(str, r['misplaced_layers']))} | {r['fixed']} | "
                    f"{r['psnr_design_db']:.2f} | {r['psnr_assembled_db']:.2f} | "
                    f"{r['psnr_resolved_true_poses_db']:.3f} | "
                    f"{r['psnr_resolved_measured_poses_db']:.3f} | {r['difference_db']:+.4f} | "
                    f"{worst['dx_mm']:.4f}, {worst['dy_mm']:.4f}; {worst['rotation_deg']:.4f}; "
                    f"{worst['scale_pct']:.4f} |\n")
    return head + "".join(body)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", default="perspective-grey")
    ap.add_argument("--iterations", type=int, default=50)
    ap.add_argument("--record", action="store_true")
    ap.add_argument("--round-trip", action="store_true",
                    help="poses measured by check-alignment from synthetic photos of the "
                         "printed PDF, against the true poses (see the docstring)")
    args = ap.parse_args()
    if args.round_trip:
        main_round_trip(args)
        return
    load0 = os.getloadavg()[0]
    t0 = time.perf_counter()
    scene = f"sample:{args.scene}"
    common = ["--layers", "5", "--iterations", str(args.iterations)]
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        base = Path(tmp)
        _run(["optimize", scene, *common, "--out", str(base / "design")])
        design = json.loads((base / "design" / "metrics.json").read_text())["psnr_as_printed_db"]
        for k in (1, 2, 3):
            sheets = [{"sheet": n, "misalignment": MISPLACED[n]} for n in range(1, k + 1)]
            poses = base / f"poses{k}.json"
            poses.write_text(json.dumps({"sheets": sheets}))
            _run(["simulate", str(base / "design"), "--poses", str(poses),
                  "--out", str(base / f"sim{k}")])
            sim = json.loads((base / f"sim{k}" / "simulate.json").read_text())
            fixed = f"1-{k + 1}"
            t = time.perf_counter()
            _run(["optimize", scene, *common, "--fixed", fixed, "--from", str(base / "design"),
                  "--poses", str(poses), "--out", str(base / f"resolved{k}")])
            solve_s = time.perf_counter() - t
            resolved = json.loads((base / f"resolved{k}" / "metrics.json").read_text())
            # control: the same re-solve of the same layers with every sheet where it belongs;
            # what solving fewer layers from a clear start gives by itself (if above the
            # design, part of the "recovery" is the re-solve, not the poses)
            _run(["optimize", scene, *common, "--fixed", fixed, "--from", str(base / "design"),
                  "--out", str(base / f"control{k}")])
            control = json.loads((base / f"control{k}" / "metrics.json").read_text())
            assembled = sim["psnr_as_printed_db"]
            got = resolved["psnr_as_printed_db"]
            ctrl = control["psnr_as_printed_db"]
            rows.append({"misplaced_layers": list(range(2, k + 2)), "fixed": fixed,
                         "resolved_layers": f"{k + 2}-5",
                         "psnr_design_db": round(design, 3),
                         "psnr_assembled_db": round(assembled, 3),
                         "loss_db": round(design - assembled, 3),
                         "psnr_resolved_db": round(got, 3),
                         "recovery_pct": round(100 * (got - assembled) / (design - assembled), 1),
                         "psnr_control_db": round(ctrl, 3),
                         "recovery_vs_control_pct": round(
                             100 * (got - assembled) / max(ctrl - assembled, 1e-9), 1),
                         "resolve_wall_s": round(solve_s, 1)})
            print(json.dumps(rows[-1]), flush=True)
    load1 = os.getloadavg()[0]
    total = time.perf_counter() - t0
    if args.record:
        stamp = dt.datetime.now().isoformat(timespec="minutes")
        head = ("| misplaced | fixed | re-solved | design dB | assembled dB | loss dB | "
                "re-solved dB | recovery | control dB | recovery of control | re-solve wall s |"
                "\n|---|---|---|---|---|---|---|---|---|---|---|\n")
        body = "".join(
            f"| {', '.join(map(str, r['misplaced_layers']))} | {r['fixed']} | "
            f"{r['resolved_layers']} | {r['psnr_design_db']:.2f} | {r['psnr_assembled_db']:.2f} | "
            f"{r['loss_db']:.2f} | {r['psnr_resolved_db']:.2f} | {r['recovery_pct']:.0f} % | "
            f"{r['psnr_control_db']:.2f} | {r['recovery_vs_control_pct']:.0f} % | "
            f"{r['resolve_wall_s']:.1f} |\n" for r in rows)
        with open(ROOT / "bench" / "RESULTS.md", "a", encoding="utf-8") as f:
            f.write(f"\n## bench_closedloop — {stamp}\n\nCommand: `python bench/bench_closedloop.py "
                    f"--scene {args.scene} --iterations {args.iterations} --record`  \n"
                    f"Machine: {machine()}  \nLoad average (1 min) before/after: {load0:.2f} / "
                    f"{load1:.2f} on {os.cpu_count()} cores; {total:.0f} s in all.  \n"
                    f"{scene}, 5 layers, SART {args.iterations} iterations, every PSNR as "
                    "printed against the input; poses in check-alignment's conventions (layer 2: "
                    "+0.4 mm right, 0.25 mm up, 0.3° clockwise; layers 3, 4: see MISPLACED). "
                    "Recovery = (re-solved − assembled) / (design − assembled). Control: the "
                    "same layers re-solved with every sheet in place (what re-solving fewer "
                    "layers gives by itself); recovery of control = (re-solved − assembled) / "
                    "(control − assembled).\n\n"
                    f"{head}{body}")


def main_round_trip(args: argparse.Namespace) -> None:
    """``--round-trip``: the round trip for 1, 2 and 3 misplaced layers, recorded with
    ``--record``."""
    load0 = os.getloadavg()[0]
    t0 = time.perf_counter()
    scene = f"sample:{args.scene}"
    common = ["--layers", "5", "--iterations", str(args.iterations)]
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        base = Path(tmp)
        _run(["optimize", scene, *common, "--out", str(base / "design")])
        _run(["pdf", str(base / "design"), "--out", str(base / "design" / "masks.pdf")])
        for k in (1, 2, 3):
            rows.append(round_trip(base, scene, common, k))
            print(json.dumps(rows[-1]), flush=True)
    load1 = os.getloadavg()[0]
    total = time.perf_counter() - t0
    if args.record:
        stamp = dt.datetime.now().isoformat(timespec="minutes")
        errors = "".join(
            f"- layers {', '.join(map(str, r['misplaced_layers']))} misplaced: "
            + "; ".join(f"layer {n}: x {e['dx_mm']:+.4f} mm, y {e['dy_mm']:+.4f} mm, "
                        f"rotation {e['rotation_deg']:+.4f}°, scale {e['scale_pct']:+.4f} %"
                        for n, e in sorted(r["pose_errors"].items())) + "\n"
            for r in rows)
        with open(ROOT / "bench" / "RESULTS.md", "a", encoding="utf-8") as f:
            f.write(f"\n## bench_closedloop --round-trip — {stamp}\n\nCommand: `python "
                    f"bench/bench_closedloop.py --round-trip --scene {args.scene} --iterations "
                    f"{args.iterations} --record`  \nMachine: {machine()}  \nLoad average "
                    f"(1 min) before/after: {load0:.2f} / {load1:.2f} on {os.cpu_count()} "
                    f"cores; {total:.0f} s in all.  \n{scene}, 5 layers, SART "
                    f"{args.iterations} iterations; the design through `layered3d pdf` "
                    "(generic-inkjet), three synthetic photos (1280×960, 0°, 18° right 5° up, "
                    "10° left 8° down, at 300 mm) of the sheets as printed with only the fixed "
                    "layers mounted, misplaced as in bench_closedloop; `check-alignment` → "
                    "`alignment.json` → `optimize --fixed --from --poses`; every PSNR as "
                    "printed, both re-solves simulated with the true poses (acceptance: "
                    "within 0.2 dB).\n\n"
                    f"{_round_trip_table(rows)}\nPose errors, measured − true:\n\n{errors}")


if __name__ == "__main__":
    main()
