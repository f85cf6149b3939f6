"""``check-alignment --update-profile OUT.toml``: the printer profile updated from the photos.

The profile the masks were printed with (``--printer``, else the one the fiducial sidecar
records) is checked against the sidecar before any work; after the comparison the measured
response (:func:`calibration.response.fit_response`) is folded into its tone curves
(:func:`calibration.response.updated_profile`) and written atomically, with a table of old
against new.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from calibration.errors import CalibrationError
from calibration.response import ResponseFit, updated_profile
from fab.mask_pdf import FIDUCIAL_SCHEMA
from fab.profile import BUILTIN_PROFILES, PrinterProfile, load_profile
from layered3d.errors import UsageError, UserError
from optimize.sidecar import load

#: Requested transmittances the comparison table shows (plus the old profile's darkest).
LEVELS = (0.1, 0.25, 0.5, 0.75, 0.9)


def old_profile(printer: str | None, sidecar: Path) -> PrinterProfile:
    """The profile the masks were printed with: ``printer``, else the sidecar's record (its
    file if it still exists, else a built-in of that name); checked against the sidecar.

    Raises
    ------
    UserError
        When neither names a loadable profile, or the profile's dpi, mirror or double
        printing differ from what the PDF was printed with.
    """
    meta = load(sidecar, FIDUCIAL_SCHEMA, "json", CalibrationError, str(sidecar))
    rec: dict[str, Any] = dict(meta.get("profile") or {})
    if printer is None:
        src, name = str(rec.get("source", "")), str(rec.get("name", ""))
        if src and Path(src).is_file():
            printer = src
        elif name in BUILTIN_PROFILES:
            printer = name
        else:
            raise UsageError(
                f"--update-profile: {sidecar} records the printer profile {name or '?'} "
                f"({src or 'no file'}), which is not found here; pass the profile the masks "
                "were printed with (--printer FILE.toml)")
    try:
        prof = load_profile(printer)
    except FileNotFoundError as exc:
        raise UsageError(f"--printer: {exc}") from None
    for key, have in (("dpi", prof.dpi), ("mirror", prof.mirror),
                      ("double_print", prof.double_print)):
        if key in rec and rec[key] != have:
            raise UserError(
                f"--printer {printer}: {key} = {have!r}, but {sidecar} was printed with "
                f"{key} = {rec[key]!r}; pass the profile the masks were printed with")
    return prof


def check_target(path: str) -> Path:
    """Refuse an ``--update-profile`` path that is not a writable ``.toml`` file name."""
    p = Path(path)
    if p.suffix.lower() != ".toml":
        raise UsageError(f"--update-profile {path}: printer profiles are TOML files; name it "
                         f"{p.with_suffix('.toml').name}")
    if p.is_dir():
        raise UsageError(f"--update-profile {path}: is a folder")
    if not p.absolute().parent.is_dir():
        raise UsageError(f"--update-profile {path}: folder {p.absolute().parent} does not exist")
    return p


def _sigma_at(resp_knots: Sequence[float], sigma: Sequence[float], t: float) -> float:
    return float(np.interp(math.log(t), np.log(np.asarray(resp_knots)), np.asarray(sigma)))


def write_update(fit: ResponseFit, old: PrinterProfile, out: Path, result: str
                 ) -> tuple[dict[str, Any], list[str]]:
    """Write the updated profile to ``out``; returns the JSON record and the lines that show
    old against new (the command prints them after its other results)."""
    new = updated_profile(old, fit, source=str(result))
    new.save(out)
    chans = [c.channel for c in fit.channels]
    lines: list[str] = []
    levels = sorted({*LEVELS, round(old.min_transmission, 4)})
    probe = np.array(levels, np.float64)
    grid = np.repeat(probe[:, None], len(chans), axis=1)  # every channel's values at once
    values_old, values_new = old.tone_map(grid), new.tone_map(grid)
    for k, resp in enumerate(fit.channels):
        lo = resp.requested_range[0]
        lines.append(f"printer response, {resp.channel}: {resp.pixels} px of {len(fit.photos)} "
              f"photo(s), requests {lo:.3f}–1 seen, printed ≈ requested^{resp.slope:.3f}")
        lines.append("  requested  printed (± bootstrap σ)   printed value (of 255) old → new")
        got = resp.printed_for(probe)
        for t, f, vo, vn in zip(levels, got, values_old[:, k], values_new[:, k], strict=True):
            if t < lo - 1e-9:
                meas = f"{f:.4f} (extrapolated)"
            else:
                meas = f"{f:.4f} ± {_sigma_at(resp.knots, resp.sigma, t):.4f}"
            lines.append(f"  {t:9.4f}  {meas:<24} {int(vo):3d} → {int(vn):3d}")
        lines.append(f"  photo vs simulation residual (rms, backlight = 1): {resp.rms_before:.4f} "
              f"with the profile as printed, {resp.rms_after:.4f} with the measured response")
    for n in fit.notes:
        lines.append(f"  note: {n}")
    lines.append(f"wrote {out} (tone curves {', '.join(chans)} updated; min transmission "
          f"{old.min_transmission:.4g} → {new.min_transmission:.4g}); print the next sheets "
          f"with --printer {out}")
    record = {"profile": str(out), "from_profile": old.source, **fit.summary(),
              "min_transmission": [old.min_transmission, new.min_transmission]}
    return record, lines
