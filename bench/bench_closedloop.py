"""Closed loop (issue 18): recovery of the PSNR lost to misplaced sheets by re-solving the
layers not yet printed around the ones already mounted, as printed.

For 1, 2 and 3 misplaced layers (layer 2, then 3, then 4 misplaced against layer 1): the
original design is simulated as assembled (``simulate --poses``), then the misplaced layers
and layer 1 are kept as printed and the rest re-solved for the stack as it is (``optimize
--fixed --from --poses``). Recovery = (PSNR_resolved − PSNR_assembled) / (PSNR_design −
PSNR_assembled), every PSNR as printed against the input.

Run: ``python bench/bench_closedloop.py [--scene perspective-grey] [--iterations 50]
[--record]`` (about 2 minutes on 2 cores).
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
from layered3d.cli import main as layered3d  # noqa: E402

#: Misplacements, in check-alignment's conventions (x right, y down, rotation clockwise):
#: layer 2 +0.4 mm right, 0.25 mm up, 0.3° clockwise (the issue's case), then layers 3 and 4.
MISPLACED = {1: {"dx_mm": 0.4, "dy_mm": -0.25, "rotation_deg": 0.3, "scale_pct": 0.0},
             2: {"dx_mm": -0.3, "dy_mm": 0.2, "rotation_deg": -0.2, "scale_pct": 0.1},
             3: {"dx_mm": 0.25, "dy_mm": 0.3, "rotation_deg": 0.25, "scale_pct": -0.1}}


def _run(argv: list[str]) -> None:
    if layered3d([*argv, "-q"]) != 0:
        raise SystemExit(f"layered3d {' '.join(argv)} failed")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", default="perspective-grey")
    ap.add_argument("--iterations", type=int, default=50)
    ap.add_argument("--record", action="store_true")
    args = ap.parse_args()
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


if __name__ == "__main__":
    main()
