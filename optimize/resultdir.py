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
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from optimize.atomic import write_bytes, write_json
from optimize.display import Display
from optimize.lightfield import Geometry, geometry_from_dict
from optimize.validation import require_finite_array

LAYERS_FILE = "layers.npz"
RESULT_FILE = "result.json"


@dataclass(frozen=True)
class StoredLayers:
    """The layers of a result directory and the display they were optimised for."""

    display: Display
    transmittance: np.ndarray
    meta: dict


@dataclass(frozen=True)
class StoredResult:
    """A result directory read back, with the light field geometry."""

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
    write_json(path, meta)


def read_layers(directory: str | os.PathLike) -> StoredLayers:
    """Read ``layers.npz`` and the ``display`` of ``result.json`` (other keys are not needed).

    Raises ``FileNotFoundError`` for a missing folder or file and ``ValueError`` naming the
    file (and key) for anything malformed or inconsistent.
    """
    d = Path(directory)
    if not d.is_dir():
        raise FileNotFoundError(f"{d}: result directory does not exist")
    layers_path, meta_path = d / LAYERS_FILE, d / RESULT_FILE
    for p in (layers_path, meta_path):
        if not p.is_file():
            raise FileNotFoundError(f"{p}: missing (is {d} an optimize result directory?)")
    try:
        meta = json.loads(meta_path.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ValueError(f"{meta_path}: not valid JSON ({exc})") from None
    if not isinstance(meta, dict) or not isinstance(meta.get("display"), dict):
        raise ValueError(f"{meta_path}: missing the 'display' table")
    try:
        display = Display.from_dict(meta["display"])
    except KeyError as exc:
        raise ValueError(f"{meta_path}: display.{exc.args[0]} is missing") from None
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{meta_path}: invalid display ({exc})") from None
    try:
        with np.load(layers_path, allow_pickle=False) as z:
            if "transmittance" not in z.files:
                raise ValueError(f"{layers_path}: has no 'transmittance' array (has: {', '.join(z.files)})")
            t = np.asarray(z["transmittance"])
    except (zipfile.BadZipFile, OSError) as exc:
        raise ValueError(f"{layers_path}: not a readable .npz file ({exc})") from None
    if t.ndim != 4 or t.shape[-1] not in (1, 3) or not np.issubdtype(t.dtype, np.floating):
        raise ValueError(f"{layers_path}: transmittance must be float (N, H, W, C) with C 1 or 3, "
                         f"got {t.dtype} {t.shape}")
    t = t.astype(np.float32, copy=False)
    require_finite_array(str(layers_path), t)
    if t.min() < 0 or t.max() > 1:
        raise ValueError(f"{layers_path}: transmittance must lie within [0, 1]")
    if t.shape[0] != display.layers:
        raise ValueError(f"{meta_path}: display.layers is {display.layers} but {LAYERS_FILE} holds "
                         f"{t.shape[0]} layers")
    if t.shape[1:3] != (display.rows, display.cols):
        raise ValueError(f"{meta_path}: display.resolution_px is [{display.rows}, {display.cols}] but "
                         f"the masks in {LAYERS_FILE} are [{t.shape[1]}, {t.shape[2]}]")
    return StoredLayers(display, t, meta)


def read_result(directory: str | os.PathLike) -> StoredResult:
    """Read a result directory including its light field geometry (what ``simulate`` needs)."""
    stored = read_layers(directory)
    meta_path = Path(directory) / RESULT_FILE
    try:
        geometry = geometry_from_dict(stored.meta["geometry"])
    except (KeyError, TypeError, ValueError) as exc:
        raise ValueError(f"{meta_path}: missing or invalid 'geometry' ({exc!r})") from None
    return StoredResult(stored.display, geometry, stored.transmittance, stored.meta)
