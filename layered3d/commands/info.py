"""``layered3d info INPUT``: what a light field is, before solving it.

Prints the detected format, grid, resolution, channels, bit depth, value range and dynamic
range, the geometry and where it came from, the memory the selection needs as float32, and
warnings (views of different exposure, saturated pixels, pixels darker than the minimum
transmission). Takes the same input and selection options as ``optimize``.
"""

from __future__ import annotations

import argparse
import json

from layered3d.commands import command_help
from layered3d.options import add_input_options, finite_float, open_input_lazy, resolve_geometry
from layered3d.spec import InputSpec
from optimize.formats.stats import BRIGHT_TARGET, exposure_outliers, light_field_stats
from optimize.lightfield import geometry_text

#: How ``optimize`` places the light field's image plane (``info`` knows no display).
IMAGE_PLANE_NOTE = ("each ray is a straight line in air through its pixel on the image plane "
                    "(zero disparity there); optimize puts that plane at --image-plane-mm Z, "
                    "air coordinates from the layers' physical mid-plane, default the stack's "
                    "apparent mid-plane (the physical one without glass)")


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``info`` subcommand."""
    p = sub.add_parser("info", help=command_help("info"),
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_input_options(p)
    p.add_argument("--min-transmission", type=finite_float, default=0.01, metavar="T",
                   help="report pixels darker than T (default 0.01)")
    p.add_argument("--no-stats", action="store_true", help="do not read the pixels")
    p.add_argument("--json", action="store_true", help="print the facts as JSON")
    p.set_defaults(func=run)


def describe(spec: InputSpec, min_transmission: float = 0.01, stats: bool = True) -> dict:
    """The facts ``info`` prints about the input of ``spec``, as a JSON-ready dict.

    ``stats`` reads the pixels (value range, dynamic range, pixels darker than
    ``min_transmission``, views of different exposure).
    """
    lazy, _options, _scene = open_input_lazy(spec)
    geometry, source, missing = resolve_geometry(spec.geometry, lazy)
    fmt = getattr(lazy.source, "stored_format", "float32")
    facts: dict = {
        "input": lazy.name, "format": lazy.format,
        "views": list(lazy.views), "resolution": list(lazy.resolution),
        "channels": lazy.channels, "bit_depth": fmt,
        "colour": ("linear" if spec.linear or not fmt.endswith("bit")
                   else "sRGB, linearised on import"),
        "memory_float32_mb": round(lazy.nbytes / 2**20, 2),
        "geometry": geometry.to_dict() if geometry else None,
        "geometry_source": source if geometry else None,
        "geometry_missing": missing,
        "details": {k: v for k, v in lazy.details.items() if k != "parameters"},
        "warnings": list(lazy.warnings),
        "image_plane": IMAGE_PLANE_NOTE,
    }
    if lazy.is_selected:
        facts["stored"] = {"views": list(lazy.full_views), "resolution": list(lazy.full_resolution)}
    if stats:
        st = light_field_stats(lazy, dark_below=min_transmission)
        facts["values"] = {"min": st.minimum, "max": st.maximum, "mean": round(st.mean, 6),
                           "min_positive": st.min_positive,
                           "dynamic_range_stops": (round(st.dynamic_range_stops, 2)
                                                   if st.dynamic_range_stops is not None else None),
                           "saturated_fraction": st.saturated_fraction,
                           "dark_fraction": st.dark_fraction}
        odd = exposure_outliers(st.view_means)
        if odd:
            worst = max(odd, key=lambda o: abs(o[2] - 1))
            facts["warnings"].append(
                f"{len(odd)} view(s) differ in mean brightness by more than 10% from the median "
                f"(view {worst[0]},{worst[1]}: ×{worst[2]:.2f}): different exposure?")
        if st.saturated_fraction > 0.001:
            facts["warnings"].append(f"{100 * st.saturated_fraction:.1f}% of pixels are saturated "
                                     "(clipped highlights look flat)")
        if st.dark_fraction > 0.001:
            ev = st.suggested_exposure(min_transmission)
            hint = (f"; a dark capture: --exposure {ev:+.1f} (stops, linear light) puts the "
                    f"brightest 0.5 % at {BRIGHT_TARGET:g}" if ev is not None else "")
            facts["warnings"].append(
                f"{100 * st.dark_fraction:.1f}% of pixels are darker than "
                f"{min_transmission:g} "
                f"and will show the minimum transmission{hint}")
            facts["suggested_exposure_ev"] = ev
    return facts


def run(args: argparse.Namespace) -> int:
    """Run ``info``."""
    f = describe(InputSpec.from_namespace(args), args.min_transmission, not args.no_stats)
    if args.json:
        print(json.dumps(f, indent=2))
        return 0
    u, v = f["views"]
    s, t = f["resolution"]
    print(f"input:       {f['input']}")
    details = "".join(f"; {k} {val}" for k, val in f["details"].items()
                      if k != "views_present")
    print(f"format:      {f['format']}{details}")
    present = f["details"].get("views_present")
    if present:  # a dataset lacking some views: which grid positions exist
        print(f"views:       {sum(r.count('#') for r in present)} of "
              f"{len(present) * len(present[0])} present (# a view, . missing; row 0 on top):")
        for row in present:
            print(f"             {' '.join(row)}")
    line = f"grid:        {u}×{v} views, {s}×{t} px, {f['channels']} channel(s)"
    if "stored" in f:
        su, sv = f["stored"]["views"]
        ss, st = f["stored"]["resolution"]
        line += f" (selected from {su}×{sv} views, {ss}×{st} px)"
    print(line)
    print(f"samples:     {f['bit_depth']}, {f['colour']}")
    if "values" in f:
        val = f["values"]
        dr = val["dynamic_range_stops"]
        print(f"values:      {val['min']:.4g} … {val['max']:.4g} (mean {val['mean']:.4g}); "
              f"dynamic range {'n/a' if dr is None else f'{dr:.1f} stops'}")
    if f["geometry"]:
        desc = geometry_text(f["geometry"])
        print(f"geometry:    {desc} (from {f['geometry_source']})")
    else:
        print(f"geometry:    not known: {f['geometry_missing']}")
    print(f"image plane: {f['image_plane']}")
    print(f"memory:      {f['memory_float32_mb']:.1f} MB as float32")
    for w in f["warnings"]:
        print(f"warning:     {w}")
    return 0
