"""Fit a printer profile's tone curves from hand-measured step-wedge transmittances.

Input is a CSV with one reading per row: ``channel,value,transmittance`` (optional columns
``step`` and ``note`` are ignored). ``value`` is the printed value of the patch (the target's
sidecar lists them: 1.0 = no ink, 0.0 = full ink); ``transmittance`` is the reading, absolute or
relative (it is normalised by the fitted transmittance of the white patch, value 1.0). Per
channel, repeated readings of a value are averaged (weighted by their count), the readings are
made monotone by isotonic regression (``scipy.optimize.isotonic_regression``), and plateaus are
merged so the stored curve is strictly increasing.
"""

from __future__ import annotations

import csv
import datetime as _dt
import io
import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.optimize import isotonic_regression

from fab.errors import FabricationError
from fab.profile import CHANNELS, PrinterProfile, ToneCurve

REQUIRED_COLUMNS = ("channel", "value", "transmittance")
OPTIONAL_COLUMNS = ("step", "note")


@dataclass(frozen=True)
class ChannelFit:
    """Diagnostics of one channel's fit."""

    channel: str
    readings: int
    points: int
    rms_residual: float
    darkest: float
    white_reading: float


@dataclass(frozen=True)
class FitResult:
    """The fitted profile and per-channel diagnostics."""

    profile: PrinterProfile
    channels: tuple[ChannelFit, ...]


def read_measurements(path: str | os.PathLike[str]) -> dict[str, list[tuple[float, float]]]:
    """Read the CSV into ``{channel: [(value, transmittance), ...]}``.

    Raises
    ------
    FabricationError
        Naming the file, row and column of the first problem.
    """
    p = Path(path)
    text = p.read_text(encoding="utf-8-sig")
    return parse_measurements(text, str(p))


def parse_measurements(text: str, source: str = "<csv>") -> dict[str, list[tuple[float, float]]]:
    """Parse measurement CSV text (see :func:`read_measurements`)."""
    rows = csv.DictReader(io.StringIO(text))
    if rows.fieldnames is None:
        header = ",".join(REQUIRED_COLUMNS)
        raise FabricationError(f"{source}: empty file (expected a header {header})")
    cols = [c.strip() for c in rows.fieldnames]
    missing = [c for c in REQUIRED_COLUMNS if c not in cols]
    if missing:
        raise FabricationError(f"{source}: missing column(s): {', '.join(missing)}")
    unknown = [c for c in cols if c not in REQUIRED_COLUMNS + OPTIONAL_COLUMNS]
    if unknown:
        raise FabricationError(
            f"{source}: unknown column(s): {', '.join(unknown)} "
            f"(allowed: {', '.join(REQUIRED_COLUMNS + OPTIONAL_COLUMNS)})"
        )
    out: dict[str, list[tuple[float, float]]] = {}
    for n, raw in enumerate(rows, start=2):
        row = {(k or "").strip(): (v or "").strip() for k, v in raw.items()}
        if not any(row.values()):
            continue
        ch = row["channel"].lower()
        if ch not in CHANNELS:
            raise FabricationError(
                f"{source}: row {n}: channel {row['channel']!r} is not one of "
                f"{', '.join(CHANNELS)}"
            )
        try:
            v, t = float(row["value"]), float(row["transmittance"])
        except ValueError as exc:
            raise FabricationError(
                f"{source}: row {n}: value and transmittance must be numbers"
            ) from exc
        if not (math.isfinite(v) and 0.0 <= v <= 1.0):
            raise FabricationError(f"{source}: row {n}: value {v!r} outside [0, 1]")
        if not (math.isfinite(t) and t > 0):
            raise FabricationError(
                f"{source}: row {n}: transmittance must be > 0, got {row['transmittance']!r} "
                "(for a reading below the instrument's floor, enter that floor)"
            )
        out.setdefault(ch, []).append((v, t))
    if not out:
        raise FabricationError(f"{source}: no readings")
    return out


def fit_channel(
    readings: list[tuple[float, float]], channel: str = "gray", source: str = "<csv>"
) -> tuple[ToneCurve, ChannelFit]:
    """Isotonic fit of one channel; returns the strictly increasing curve and diagnostics."""
    a = np.asarray(readings, dtype=np.float64)
    values, inverse = np.unique(a[:, 0], return_inverse=True)
    counts = np.bincount(inverse).astype(np.float64)
    means = np.bincount(inverse, weights=a[:, 1]) / counts
    where = f"{source}: channel {channel}"
    if len(values) < 2:
        raise FabricationError(f"{where}: needs readings at 2 or more printed values")
    if values[-1] != 1.0:
        raise FabricationError(f"{where}: no reading of the white patch (value 1.0)")
    fitted = isotonic_regression(means, weights=counts, increasing=True).x
    white = float(fitted[-1])
    rms = float(np.sqrt(np.mean((fitted[inverse] - a[:, 1]) ** 2)) / white)
    rel = np.minimum(fitted / white, 1.0)
    # merge plateaus (equal fitted transmittance) into one point each
    keep_v, keep_t = [], []
    start = 0
    for i in range(1, len(rel) + 1):
        if i == len(rel) or rel[i] > rel[start] * (1 + 1e-9):
            block = values[start:i]
            if start == 0:
                rep = block.min()  # darkest plateau: full ink
            elif i == len(rel):
                rep = block.max()  # white plateau: no ink
            else:
                rep = float(block.mean())
            keep_v.append(float(rep))
            keep_t.append(float(rel[start]))
            start = i
    if len(keep_v) < 2:
        raise FabricationError(
            f"{where}: the measured transmittance does not change with the printed value"
        )
    curve = ToneCurve(tuple(keep_v), tuple(keep_t))
    diag = ChannelFit(channel, len(a), len(keep_v), rms, keep_t[0], white)
    return curve, diag


def fit_profile(
    measurements: dict[str, list[tuple[float, float]]],
    base: PrinterProfile,
    *,
    name: str | None = None,
    printer: str | None = None,
    media: str | None = None,
    dpi: float | None = None,
    source: str = "<csv>",
) -> FitResult:
    """Build a calibrated profile: tone curves and min transmission fitted, the rest from
    ``base`` (or the keyword arguments).

    Raises
    ------
    FabricationError
        For readings that cannot be fitted (or ``ProfileError`` for an invalid result).
    """
    if "gray" not in measurements:
        raise FabricationError(f"{source}: no readings of the gray wedge (channel gray)")
    curves, diags = {}, []
    for ch in CHANNELS:
        if ch in measurements:
            curves[ch], d = fit_channel(measurements[ch], ch, source)
            diags.append(d)
    min_t = max(c.darkest for c in curves.values())
    profile = base.with_changes(
        name=name or f"{base.name}-fitted",
        printer=printer or base.printer,
        media=media or base.media,
        dpi=float(dpi) if dpi is not None else base.dpi,
        tone_curves=curves,
        min_transmission=min_t,
        calibrated=True,
        description=f"Tone curves fitted from {Path(source).name} (isotonic regression).",
        created=_dt.datetime.now().replace(microsecond=0).isoformat(),
        source=source,
    )
    return FitResult(profile, tuple(diags))
