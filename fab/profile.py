"""Printer profiles: what a printer and medium can print, read from and written to TOML.

A profile holds the printer resolution, one tone curve per channel (printed value →
measured transmittance, monotone, stored as measured points), the darkest printable
transmittance, the ink point-spread function, the mirror flag and the double-printing flag.
The file format is documented key by key in ``fab/README.md``; :func:`load_profile` rejects
unknown keys and every inconsistent value with a message naming the file and the key.
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import tomli_w

from fab.errors import ProfileError
from optimize.atomic import write_bytes
from optimize.sidecar import Bool, Float, List, Schema, Str, Table, parse_text, read_document, validate

#: Value of the ``format`` key of every profile file.
PROFILE_FORMAT = "layered3d-printer-profile"
#: The profile format version this module reads and writes.
PROFILE_VERSION = 1
#: Tone-curve channels; ``gray`` is required, ``red``/``green``/``blue`` come all or none.
CHANNELS = ("gray", "red", "green", "blue")
RGB = ("red", "green", "blue")
PSF_MODELS = ("none", "gaussian", "kernel")

_BUILTIN_DIR = Path(__file__).with_name("profiles")
#: Built-in profiles by name (``--printer NAME``); ``default`` is an alias.
BUILTIN_PROFILES: dict[str, Path] = {
    "generic-inkjet": _BUILTIN_DIR / "generic_inkjet.toml",
    "default": _BUILTIN_DIR / "generic_inkjet.toml",
}
#: Profile of ``pdf`` and ``demo`` when none is named (uncalibrated; the output says so).
DEFAULT_PRINTER = "generic-inkjet"


@dataclass(frozen=True)
class ToneCurve:
    """Measured tone curve of one channel.

    Parameters
    ----------
    value
        Printed values in [0, 1] (0 = full ink, 1 = no ink), strictly increasing.
    transmittance
        Measured transmittance relative to the unprinted film, in (0, 1], strictly
        increasing with ``value``.
    """

    value: tuple[float, ...]
    transmittance: tuple[float, ...]

    def __post_init__(self) -> None:
        _check_curve(self.value, self.transmittance, "tone_curve")

    @property
    def darkest(self) -> float:
        """The darkest transmittance the curve reaches (at its smallest value)."""
        return self.transmittance[0]

    def value_for(self, transmittance: np.ndarray) -> np.ndarray:
        """Printed value that gives each requested transmittance (monotone interpolation).

        Requests outside the measured range are clamped to its ends.
        """
        t = np.asarray(transmittance, dtype=np.float64)
        tt = np.asarray(self.transmittance)
        vv = np.asarray(self.value)
        t = np.clip(t, tt[0], tt[-1])
        if len(tt) == 2:
            out = np.interp(t, tt, vv)
        else:
            from scipy.interpolate import PchipInterpolator  # here: optimize starts without scipy

            out = PchipInterpolator(tt, vv, extrapolate=False)(t)
        return np.clip(out, vv[0], vv[-1])

    def transmittance_for(self, value: np.ndarray) -> np.ndarray:
        """Transmittance printed for each value (the measured curve, interpolated monotonically)."""
        v = np.asarray(value, dtype=np.float64)
        tt = np.asarray(self.transmittance)
        vv = np.asarray(self.value)
        v = np.clip(v, vv[0], vv[-1])
        if len(vv) == 2:
            return np.interp(v, vv, tt)
        from scipy.interpolate import PchipInterpolator  # here: optimize starts without scipy

        return PchipInterpolator(vv, tt, extrapolate=False)(v)


@dataclass(frozen=True)
class PSFSpec:
    """Ink point-spread function, in printer pixels.

    Parameters
    ----------
    model
        ``"none"`` (no spread), ``"gaussian"`` (``sigma_px``) or ``"kernel"`` (``kernel``).
    sigma_px
        Gaussian standard deviation in printer pixels (``model = "gaussian"``).
    kernel
        Measured kernel sampled at printer pixels, odd side lengths, non-negative; it is
        normalised to unit sum (``model = "kernel"``).
    """

    model: str = "none"
    sigma_px: float = 0.0
    kernel: tuple[tuple[float, ...], ...] | None = None

    def kernel_array(self) -> np.ndarray | None:
        """The measured kernel as a float64 array with unit sum, or ``None``."""
        if self.kernel is None:
            return None
        k = np.asarray(self.kernel, dtype=np.float64)
        return k / k.sum()


def printed_grid(native: int, layer: int) -> int:
    """Printer pixels a mask of ``layer`` pixels is printed on, along one axis whose extent
    holds ``native`` printer pixels: ``k · layer`` (every layer pixel ``k`` printer pixels,
    repeated) where that is within ``k / 2`` printer pixels of ``native`` (the layer pitch a
    whole number of printer pixels); else ``native`` (each printer pixel takes the layer pixel
    its centre lies in: squares of ``k`` or ``k + 1`` pixels); ``layer`` itself where the layers
    are as fine as the printer or finer (its driver resamples them)."""
    if layer >= native:
        return layer
    k = max(1, round(native / layer))
    return k * layer if abs(k * layer - native) <= k / 2 else native


def aligned_pixels(native: int, matched: int) -> int:
    """The coarsest layer pixel count along an axis of ``native`` printer pixels whose pixels
    are a whole number ``k`` of printer pixels (``round(native / k)``, printed on ``k`` each by
    :func:`printed_grid`) and that is at least ``matched``; ``native`` where ``matched`` is as
    fine."""
    if matched >= native:
        return native
    return max(1, round(native / max(1, native // max(1, matched))))


@dataclass(frozen=True)
class PrinterProfile:
    """A printer + medium profile (see ``fab/README.md`` for the file format).

    ``min_transmission`` is the darkest transmittance one sheet can print;
    :attr:`layer_min_transmission` is what one *layer* reaches (squared when every layer is
    printed on two sheets), the value the optimizer should use as its minimum transmission.
    """

    name: str
    printer: str
    media: str
    dpi: float
    tone_curves: Mapping[str, ToneCurve]
    min_transmission: float
    description: str = ""
    calibrated: bool = False
    mirror: bool = False
    double_print: bool = False
    psf: PSFSpec = field(default_factory=PSFSpec)
    created: str = ""
    source: str = "<memory>"

    def __post_init__(self) -> None:
        where = self.source
        if not isinstance(self.dpi, int | float) or isinstance(self.dpi, bool):
            raise ProfileError(f"{where}: dpi must be a number, got {self.dpi!r}")
        if not math.isfinite(self.dpi) or self.dpi <= 0:
            raise ProfileError(f"{where}: dpi must be > 0, got {self.dpi!r}")
        if "gray" not in self.tone_curves:
            raise ProfileError(f"{where}: tone_curve.gray is missing")
        present = [c for c in RGB if c in self.tone_curves]
        if present and len(present) != 3:
            missing = ", ".join(f"tone_curve.{c}" for c in RGB if c not in self.tone_curves)
            raise ProfileError(f"{where}: {missing} missing (red, green and blue come together)")
        extra = set(self.tone_curves) - set(CHANNELS)
        if extra:
            names = ", ".join(sorted(extra))
            raise ProfileError(f"{where}: unknown tone_curve channel(s): {names}")
        m = self.min_transmission
        if not (isinstance(m, int | float) and math.isfinite(m) and 0 < m < 1):
            raise ProfileError(f"{where}: min_transmission must be in (0, 1), got {m!r}")
        for name, curve in self.tone_curves.items():
            if m < curve.darkest - 1e-12:
                raise ProfileError(
                    f"{where}: min_transmission {m:g} is darker than tone_curve.{name} reaches "
                    f"({curve.darkest:g})"
                )

    @property
    def pixel_mm(self) -> float:
        """Printer pixel pitch in mm."""
        return 25.4 / self.dpi

    def native_pixels(self, size_mm: Sequence[float]) -> tuple[int, int]:
        """The printer's own pixels over a mask of ``size_mm`` (height, width): the layer
        resolution of a solve at the printer's resolution (``--resolution native``)."""
        return (max(1, round(float(size_mm[0]) / self.pixel_mm)),
                max(1, round(float(size_mm[1]) / self.pixel_mm)))

    def printed_pixels(self, size_mm: Sequence[float],
                       resolution: Sequence[int]) -> tuple[int, int]:
        """The pixel grid a mask of ``size_mm`` solved at ``resolution`` (rows, cols) is printed
        on, the raster of its PDF image (per axis, :func:`printed_grid`): layers coarser than the
        printer become squares of printer pixels, upsampled without interpolation."""
        native = self.native_pixels(size_mm)
        return (printed_grid(native[0], int(resolution[0])),
                printed_grid(native[1], int(resolution[1])))

    def aligned_resolution(self, size_mm: Sequence[float],
                           matched: Sequence[int]) -> tuple[int, int]:
        """The layer resolution of a printer solve (per axis, :func:`aligned_pixels`): at
        least ``matched`` (the light field's sampling) and every layer pixel a whole number of
        printer pixels, at most the printer's own."""
        native = self.native_pixels(size_mm)
        return (aligned_pixels(native[0], int(matched[0])),
                aligned_pixels(native[1], int(matched[1])))

    @property
    def layer_min_transmission(self) -> float:
        """Darkest transmittance of one layer (``min_transmission**2`` when double printing)."""
        return self.min_transmission**2 if self.double_print else self.min_transmission

    @property
    def sheets_per_layer(self) -> int:
        """Number of printed sheets per layer (2 with double printing)."""
        return 2 if self.double_print else 1

    @property
    def has_rgb(self) -> bool:
        """Whether the profile has separate red, green and blue curves."""
        return all(c in self.tone_curves for c in RGB)

    def curves_for(self, channels: int) -> list[ToneCurve]:
        """The tone curve of each mask channel (1: gray; 3: red, green, blue or gray thrice)."""
        if channels == 1:
            return [self.tone_curves["gray"]]
        if channels == 3:
            if self.has_rgb:
                return [self.tone_curves[c] for c in RGB]
            return [self.tone_curves["gray"]] * 3
        raise ValueError(f"masks must have 1 or 3 channels, got {channels}")

    def sheet_transmittance(self, layers: np.ndarray) -> np.ndarray:
        """Transmittance each printed sheet must have (``sqrt`` of the layer's when doubling)."""
        t = np.asarray(layers, dtype=np.float64)
        return np.sqrt(t) if self.double_print else t

    def tone_map(self, transmittance: np.ndarray) -> np.ndarray:
        """Map sheet transmittances ``(..., C)`` to 8-bit printed values ``(..., C)``.

        Requests darker than ``min_transmission`` are clamped to it, brighter than 1 to 1.
        """
        t = np.asarray(transmittance, dtype=np.float64)
        if t.ndim < 1 or t.shape[-1] not in (1, 3):
            raise ValueError(f"transmittance must end in a channel axis of 1 or 3, got {t.shape}")
        if not np.all(np.isfinite(t)):
            raise ValueError("transmittance contains NaN or infinite values")
        t = np.clip(t, self.min_transmission, 1.0)
        out = np.empty(t.shape, dtype=np.uint8)
        for c, curve in enumerate(self.curves_for(t.shape[-1])):
            v = curve.value_for(t[..., c])
            out[..., c] = np.clip(np.rint(v * 255.0), 0, 255).astype(np.uint8)
        return out

    def to_toml(self) -> str:
        """The profile as TOML text (readable back by :func:`parse_profile`; written by
        tomli-w, so any string, control characters included, reads back unchanged)."""
        data: dict[str, Any] = {
            "format": PROFILE_FORMAT, "version": PROFILE_VERSION, "name": self.name,
            "description": self.description, "calibrated": bool(self.calibrated),
            "printer": self.printer, "media": self.media, "dpi": float(self.dpi),
            "min_transmission": float(self.min_transmission), "mirror": bool(self.mirror),
            "double_print": bool(self.double_print),
        }
        if self.created:
            data["created"] = self.created
        psf: dict[str, Any] = {"model": self.psf.model}
        if self.psf.model == "gaussian":
            psf["sigma_px"] = float(self.psf.sigma_px)
        if self.psf.kernel is not None:
            psf["kernel"] = [[float(x) for x in row] for row in self.psf.kernel]
        data["psf"] = psf
        curves = {name: {"value": [float(x) for x in self.tone_curves[name].value],
                         "transmittance": [float(x) for x in self.tone_curves[name].transmittance]}
                  for name in CHANNELS if name in self.tone_curves}
        if curves:
            data["tone_curve"] = curves
        header = "# layered3d printer profile; format documented in fab/README.md\n"
        return header + tomli_w.dumps(data)

    def save(self, path: str | os.PathLike[str]) -> None:
        """Write the profile to ``path`` atomically."""
        write_bytes(path, self.to_toml().encode("utf-8"))

    def with_changes(self, **changes: Any) -> PrinterProfile:
        """A copy with some fields replaced (validated again)."""
        return replace(self, **changes)


def _check_curve(value: Sequence[float], transmittance: Sequence[float], where: str) -> None:
    v = np.asarray(value, dtype=np.float64)
    t = np.asarray(transmittance, dtype=np.float64)
    if v.ndim != 1 or t.ndim != 1 or len(v) != len(t):
        raise ProfileError(f"{where}: value and transmittance must be lists of equal length")
    if len(v) < 2:
        raise ProfileError(f"{where}: needs at least 2 points, got {len(v)}")
    if not (np.all(np.isfinite(v)) and np.all(np.isfinite(t))):
        raise ProfileError(f"{where}: contains NaN or infinite numbers")
    if np.any(v < 0) or np.any(v > 1):
        raise ProfileError(f"{where}.value: printed values must lie in [0, 1]")
    if np.any(t <= 0) or np.any(t > 1):
        raise ProfileError(f"{where}.transmittance: transmittances must lie in (0, 1]")
    if np.any(np.diff(v) <= 0):
        i = int(np.argmax(np.diff(v) <= 0))
        raise ProfileError(
            f"{where}.value: must be strictly increasing (point {i + 1}: {v[i + 1]:g} "
            f"after {v[i]:g})"
        )
    if np.any(np.diff(t) <= 0):
        i = int(np.argmax(np.diff(t) <= 0))
        raise ProfileError(
            f"{where}.transmittance: tone curve is not monotone: transmittance must increase "
            f"with the printed value (point {i + 1}: {t[i + 1]:g} after {t[i]:g})"
        )


_CURVE_SCHEMA = Schema({"value": List(item=Float(), required=True),
                        "transmittance": List(item=Float(), required=True)}, what="tone curve")
_PSF_SCHEMA = Schema({"model": Str(choices=PSF_MODELS, default="none"),
                      "sigma_px": Float(min=0), "kernel": List(item=List(item=Float()))},
                     what="psf table")
#: A profile file (documented in ``fab/README.md``): unknown keys are refused everywhere.
PROFILE_SCHEMA = Schema(
    {
        "name": Str(required=True),
        "printer": Str(required=True),
        "media": Str(required=True),
        "description": Str(default=""),
        "calibrated": Bool(default=False),
        "dpi": Float(min=0, min_open=True, required=True),
        "min_transmission": Float(min=0, max=1, min_open=True, max_open=True),
        "mirror": Bool(default=False),
        "double_print": Bool(default=False),
        "created": Str(default=""),
        "tone_curve": Table(required=True, schema=Schema(
            {c: Table(schema=_CURVE_SCHEMA, required=c == "gray") for c in CHANNELS},
            what="tone_curve table")),
        "psf": Table(schema=_PSF_SCHEMA, default={"model": "none"}),
    },
    what="printer profile", format=PROFILE_FORMAT, version=PROFILE_VERSION,
    version_required=True, error=ProfileError)


def profile_from_dict(data: Mapping[str, Any], source: str = "<memory>") -> PrinterProfile:
    """Build a :class:`PrinterProfile` from parsed TOML (:data:`PROFILE_SCHEMA`), rejecting
    unknown keys.

    Raises
    ------
    ProfileError
        Naming ``source`` and the offending key.
    """
    w = source
    d = validate(dict(data), PROFILE_SCHEMA, w)
    curves: dict[str, ToneCurve] = {}
    for ch, spec in d["tone_curve"].items():
        _check_curve(spec["value"], spec["transmittance"], f"{w}: tone_curve.{ch}")
        curves[ch] = ToneCurve(tuple(spec["value"]), tuple(spec["transmittance"]))
    psf = _parse_psf(d["psf"], w)
    min_t = d.get("min_transmission", max(c.darkest for c in curves.values()))
    return PrinterProfile(
        name=d["name"], printer=d["printer"], media=d["media"], description=d["description"],
        calibrated=d["calibrated"], dpi=d["dpi"], min_transmission=min_t, mirror=d["mirror"],
        double_print=d["double_print"], created=d["created"], tone_curves=curves, psf=psf,
        source=source,
    )


def _parse_psf(spec: dict[str, Any], w: str) -> PSFSpec:
    """The psf table, checked by :data:`_PSF_SCHEMA`: the keys each model takes."""
    model = spec["model"]
    if model == "gaussian":
        if "sigma_px" not in spec:
            raise ProfileError(f"{w}: psf.sigma_px is required for psf.model = 'gaussian'")
        if "kernel" in spec:
            raise ProfileError(f"{w}: psf.kernel is only allowed with psf.model = 'kernel'")
        return PSFSpec("gaussian", spec["sigma_px"], None)
    if model == "kernel":
        if "sigma_px" in spec:
            raise ProfileError(f"{w}: psf.sigma_px is only allowed with psf.model = 'gaussian'")
        return PSFSpec("kernel", 0.0, _check_kernel(spec.get("kernel"), w))
    if set(spec) - {"model"}:
        raise ProfileError(f"{w}: psf.model = 'none' takes no other psf keys")
    return PSFSpec("none", 0.0, None)


def _check_kernel(kernel: Any, w: str) -> tuple[tuple[float, ...], ...]:
    if kernel is None:
        raise ProfileError(f"{w}: psf.kernel is required for psf.model = 'kernel'")
    try:
        k = np.asarray(kernel, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ProfileError(f"{w}: psf.kernel must be a rectangular list of number lists") from exc
    if k.ndim != 2 or k.shape[0] % 2 == 0 or k.shape[1] % 2 == 0:
        raise ProfileError(f"{w}: psf.kernel must be 2-D with odd side lengths, got {k.shape}")
    if not np.all(np.isfinite(k)) or np.any(k < 0) or k.sum() <= 0:
        raise ProfileError(f"{w}: psf.kernel must be finite, non-negative, with a positive sum")
    return tuple(tuple(float(x) for x in row) for row in k)


def parse_profile(text: str, source: str = "<string>") -> PrinterProfile:
    """Parse profile TOML text (see :func:`profile_from_dict`); a syntax error names its line."""
    return profile_from_dict(parse_text(text, "toml", source, ProfileError), source)


def load_profile(path_or_name: str | os.PathLike[str]) -> PrinterProfile:
    """Load a profile from a TOML file, or a built-in one by name (``generic-inkjet``).

    Raises
    ------
    ProfileError
        For an invalid profile; ``FileNotFoundError`` when neither a file nor a built-in name.
    """
    key = os.fspath(path_or_name)
    if key in BUILTIN_PROFILES and not Path(key).exists():
        path = BUILTIN_PROFILES[key]
    else:
        path = Path(key)
    if not path.is_file():
        names = ", ".join(sorted(BUILTIN_PROFILES))
        raise FileNotFoundError(
            f"printer profile {key!r}: no such file and no built-in profile of that name "
            f"(built-in: {names})"
        )
    return profile_from_dict(read_document(path, "toml", ProfileError), str(path))
