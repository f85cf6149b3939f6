"""Read an optimizer result directory (``layers.npz`` + ``result.json``).

The contract: ``layers.npz`` holds ``transmittance``, float32 ``(N, H, W, C)`` in
``[t_min, 1]`` with ``C`` 1 or 3, layer 0 nearest the backlight, image row 0 at the top;
``result.json`` holds ``display`` (``layers``, ``resolution_px`` ``[H, W]``,
``layer_size_mm`` ``[height, width]``, ``thickness_mm``, ``layer_z_mm``, ``min_transmission``),
``scene`` and ``created``. Other keys are ignored.
"""

from __future__ import annotations

import json
import math
import os
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from fab.errors import FabricationError


@dataclass(frozen=True)
class OptimizedLayers:
    """Masks and the display geometry they were optimised for.

    Attributes
    ----------
    transmittance
        float32 ``(N, H, W, C)``; layer 0 nearest the backlight, row 0 at the top.
    layer_size_mm
        ``(height, width)`` of every layer in mm.
    layer_z_mm
        Depth of each layer in mm (grows toward the viewer).
    thickness_mm, min_transmission, scene, created
        As in ``result.json``.
    """

    transmittance: np.ndarray
    layer_size_mm: tuple[float, float]
    layer_z_mm: tuple[float, ...]
    thickness_mm: float
    min_transmission: float
    scene: str
    created: str

    @property
    def n_layers(self) -> int:
        """Number of layers ``N``."""
        return int(self.transmittance.shape[0])


def _fail(where: Path, msg: str) -> FabricationError:
    return FabricationError(f"{where}: {msg}")


def _pos_number(x: Any, where: Path, key: str) -> float:
    if isinstance(x, bool) or not isinstance(x, int | float) or not math.isfinite(x) or x <= 0:
        raise _fail(where, f"{key} must be a positive number, got {x!r}")
    return float(x)


def load_result(result_dir: str | os.PathLike[str]) -> OptimizedLayers:
    """Load and validate a result directory.

    Raises
    ------
    FileNotFoundError
        When the folder or one of its two files is missing.
    FabricationError
        When a file is malformed or the two disagree; the message names file and key.
    """
    root = Path(result_dir)
    if not root.is_dir():
        raise FileNotFoundError(f"{root}: result directory does not exist")
    jpath, npath = root / "result.json", root / "layers.npz"
    for p in (jpath, npath):
        if not p.is_file():
            raise FileNotFoundError(f"{p}: missing (expected an optimizer result directory)")
    try:
        meta = json.loads(jpath.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise _fail(jpath, f"not valid JSON: {exc}") from exc
    if not isinstance(meta, dict) or not isinstance(meta.get("display"), dict):
        raise _fail(jpath, "missing the 'display' table")
    d = meta["display"]
    for key in ("layers", "resolution_px", "layer_size_mm", "thickness_mm", "layer_z_mm"):
        if key not in d:
            raise _fail(jpath, f"display.{key} is missing")
    try:
        with np.load(npath, allow_pickle=False) as z:
            if "transmittance" not in z.files:
                raise _fail(npath, f"has no 'transmittance' array (has: {', '.join(z.files)})")
            t = np.asarray(z["transmittance"])
    except (zipfile.BadZipFile, ValueError) as exc:
        if isinstance(exc, FabricationError):
            raise
        raise _fail(npath, f"not a readable .npz file: {exc}") from exc
    if t.ndim != 4 or t.shape[-1] not in (1, 3):
        raise _fail(npath, f"transmittance must be (N, H, W, C) with C 1 or 3, got {t.shape}")
    if not np.issubdtype(t.dtype, np.floating):
        raise _fail(npath, f"transmittance must be floating point, got {t.dtype}")
    t = t.astype(np.float32, copy=False)
    if not np.all(np.isfinite(t)) or t.min() < 0 or t.max() > 1:
        raise _fail(npath, "transmittance must be finite and within [0, 1]")
    n, h, w, _ = t.shape
    if d["layers"] != n:
        raise _fail(jpath, f"display.layers is {d['layers']!r} but layers.npz has {n} layers")
    if list(d["resolution_px"]) != [h, w]:
        raise _fail(jpath, f"display.resolution_px is {d['resolution_px']!r}, masks are {[h, w]}")
    size = d["layer_size_mm"]
    if not isinstance(size, list) or len(size) != 2:
        raise _fail(jpath, f"display.layer_size_mm must be [height_mm, width_mm], got {size!r}")
    hmm = _pos_number(size[0], jpath, "display.layer_size_mm[0]")
    wmm = _pos_number(size[1], jpath, "display.layer_size_mm[1]")
    z = d["layer_z_mm"]
    if not isinstance(z, list) or len(z) != n:
        raise _fail(jpath, f"display.layer_z_mm must list {n} depths, got {z!r}")
    if not all(isinstance(x, int | float) and not isinstance(x, bool) for x in z):
        raise _fail(jpath, "display.layer_z_mm must hold numbers")
    return OptimizedLayers(
        transmittance=t,
        layer_size_mm=(hmm, wmm),
        layer_z_mm=tuple(float(x) for x in z),
        thickness_mm=float(d["thickness_mm"]),
        min_transmission=float(d.get("min_transmission", float(t.min()))),
        scene=str(meta.get("scene", "")),
        created=str(meta.get("created", "")),
    )


def write_result(
    result_dir: str | os.PathLike[str],
    transmittance: np.ndarray,
    layer_size_mm: tuple[float, float],
    layer_z_mm: list[float],
    *,
    thickness_mm: float | None = None,
    scene: str = "test",
    created: str = "2024-01-01T00:00:00",
) -> Path:
    """Write a result directory in the optimizer's format (for tests and examples)."""
    root = Path(result_dir)
    root.mkdir(parents=True, exist_ok=True)
    t = np.asarray(transmittance, dtype=np.float32)
    n, h, w, _ = t.shape
    np.savez(root / "layers.npz", transmittance=t)
    meta = {
        "display": {
            "layers": n,
            "resolution_px": [h, w],
            "layer_size_mm": [float(layer_size_mm[0]), float(layer_size_mm[1])],
            "thickness_mm": float(
                thickness_mm if thickness_mm is not None else max(layer_z_mm) - min(layer_z_mm)
            ),
            "layer_z_mm": [float(x) for x in layer_z_mm],
            "min_transmission": float(t.min()),
        },
        "scene": scene,
        "created": created,
        "solver": {"name": "ignored-by-fab"},
    }
    (root / "result.json").write_text(json.dumps(meta, indent=2), encoding="utf-8")
    return root
