"""``layered3d camera-calibrate PHOTOS... --board board.json --out camera.json``."""

from __future__ import annotations

import argparse

from layered3d.commands import command_help
from layered3d.console import progress, say, warn


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``camera-calibrate`` subcommand."""
    p = subparsers.add_parser(
        "camera-calibrate", help=command_help("camera-calibrate"),
        description="Detect the ChArUco board in every photo and fit the camera matrix and "
        "lens distortion (OpenCV calibrateCamera). Use the same camera, zoom, focus and image "
        "size as for the alignment photos.")
    p.add_argument("photos", nargs="+", metavar="PHOTO", help="photos of the board")
    p.add_argument("--board", required=True, metavar="JSON",
                   help="board description from `layered3d charuco-board`")
    p.add_argument("--out", required=True, metavar="JSON", help="camera.json to write")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Run ``layered3d camera-calibrate``."""
    # here, not at import: OpenCV and the board's PDF writer; --help needs neither (issue 17)
    from calibration.charuco import calibrate_camera, load_board
    from calibration.photo import read_photo

    spec = load_board(args.board)
    photos = [(p, read_photo(p)) for p in args.photos]
    run_ = calibrate_camera(photos, spec, source=", ".join(args.photos[:3]) +
                            (" ..." if len(args.photos) > 3 else ""),
                            progress=lambda m: progress(f"  {m}"))
    run_.camera.save(args.out)
    k = run_.camera.matrix
    say(f"wrote {args.out}: fx {k[0, 0]:.1f} px, fy {k[1, 1]:.1f} px, principal point "
          f"({k[0, 2]:.1f}, {k[1, 2]:.1f}), rms {run_.camera.rms_px:.3f} px from "
          f"{len(run_.used)} photos")
    worst = max(run_.per_photo_rms_px)
    if worst > 1.0:
        warn(f"a photo reprojects with {worst:.2f} px rms; blurred or bent board?")
    for s in run_.skipped:
        say(f"skipped {s}: too few board corners")
    return 0
