"""The result directory contract shared by ``optimize``, ``simulate``, ``fab`` and ``calibration``.

``DIR/layers.npz``
    key ``transmittance``: float32 ``(N, H, W, C)`` in ``[t_min, 1]``; layer 0 is nearest the
    backlight, image row 0 is the top.
``DIR/result.json``
    ``display`` (see :meth:`Display.to_dict`), ``geometry`` (the light field's), ``views``
    ``[U, V]``, ``resolution`` ``[S, T]``, ``channels``, ``interpolation``, ``input``, ``scene``,
    ``solver``, ``created`` (ISO 8601) and the final ``metrics``.
"""

from __future__ import annotations

import io
import json
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from optimize.atomic import write_bytes, write_text
from optimize.display import Display
from optimize.lightfield import Geometry, geometry_from_dict
from optimize.validation import require_finite_array

LAYERS_FILE = "layers.npz"
RESULT_FILE = "result.json"


@dataclass(frozen=True)
class StoredResult:
    """A result directory read back."""

    display: Display
    geometry: Geometry
    transmittance: np.ndarray
    meta: dict


def write_layers(path: str | os.PathLike, transmittance: np.ndarray) -> None:
    """Write ``layers.npz`` (compressed, key ``transmittance``) atomically."""
    buf = io.BytesIO()
    np.savez_compressed(buf, transmittance=np.asarray(transmittance, dtype=np.float32))
    write_bytes(path, buf.getvalue())


def write_result_json(path: str | os.PathLike, meta: dict) -> None:
    """Write ``result.json`` atomically (pretty-printed, no NaN/Inf allowed)."""
    write_text(path, json.dumps(meta, indent=2, allow_nan=False) + "\n")


def read_result(directory: str | os.PathLike) -> StoredResult:
    """Read a result directory; raises ``ValueError`` naming the file on any inconsistency."""
    d = Path(directory)
    layers_path, meta_path = d / LAYERS_FILE, d / RESULT_FILE
    for p in (layers_path, meta_path):
        if not p.is_file():
            raise FileNotFoundError(f"{p}: missing (is {d} an optimize result directory?)")
    try:
        meta = json.loads(meta_path.read_text(encoding="utf-8"))
        display = Display.from_dict(meta["display"])
        geometry = geometry_from_dict(meta["geometry"])
    except (json.JSONDecodeError, KeyError, TypeError) as exc:
        raise ValueError(f"{meta_path}: malformed result description ({exc!r})") from None
    try:
        with np.load(layers_path, allow_pickle=False) as z:
            t = np.asarray(z["transmittance"], dtype=np.float32)
    except KeyError:
        raise ValueError(f"{layers_path}: has no 'transmittance' array") from None
    expected = (display.layers, display.rows, display.cols)
    if t.ndim != 4 or t.shape[:3] != expected:
        raise ValueError(f"{layers_path}: transmittance has shape {t.shape}, result.json says {expected}")
    require_finite_array(str(layers_path), t)
    return StoredResult(display, geometry, t, meta)
