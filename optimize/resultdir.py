"""The result directory contract shared by ``optimize``, ``simulate``, ``fab`` and ``calibration``.

``DIR/layers.npz``
    key ``transmittance``: float32 ``(N, H, W, C)`` in ``[t_min, 1]``; layer 0 is nearest the
    backlight, image row 0 is the top.
``DIR/result.json``
    One versioned schema, :class:`ResultRecord` (``schema``, ``version``): ``display`` (see
    :meth:`Display.to_dict`), ``geometry`` (the light field's), ``views`` ``[U, V]``,
    ``resolution`` ``[S, T]``, ``channels``, ``interpolation``, ``input``, ``scene``,
    ``solver``, ``created`` (ISO 8601), the final ``metrics``, ``printer``, ``ray_samples``,
    ``view_samples``, ``input_options`` and ``job`` (for ``rerun``). Files written before the
    version field (version 1) load with the same defaults; a newer version is refused with a
    message saying so.
"""

from __future__ import annotations

import io
import json
import os
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from optimize.atomic import write_bytes, write_json
from optimize.display import Display
from optimize.lightfield import Geometry, geometry_from_dict
from optimize.validation import require_finite_array

LAYERS_FILE = "layers.npz"
RESULT_FILE = "result.json"
#: ``schema`` of ``result.json``.
RESULT_SCHEMA = "layered3d-result"
#: Version of ``result.json`` written; 1 is every file written before the field existed.
RESULT_VERSION = 2


def _pair(value: object, key: str, source: str) -> tuple[int, int] | None:
    if value is None:
        return None
    if not (isinstance(value, list | tuple) and len(value) == 2
            and all(isinstance(v, int) and not isinstance(v, bool) and v >= 1 for v in value)):
        raise ValueError(f"{source}: '{key}' must be two integers >= 1, got {value!r}")
    return (int(value[0]), int(value[1]))


def _table(value: object, key: str, source: str) -> dict | None:
    if value is None:
        return None
    if not isinstance(value, dict):
        raise ValueError(f"{source}: '{key}' must be a table, got {type(value).__name__}")
    return dict(value)


@dataclass(frozen=True)
class ResultRecord:
    """``result.json``: what a result directory says about its layers (the one schema the
    pipeline writes and ``simulate``, ``pdf``, ``check-alignment`` and ``rerun`` read).

    Attributes
    ----------
    display
        The display the layers were optimised for (stack and image plane included).
    geometry
        The light field geometry (:meth:`Geometry.to_dict`), ``None`` where unknown.
    views, resolution, channels
        Of the light field solved.
    interpolation, ray_samples, view_samples
        The solver model's weights and rays per view pixel; the as-printed model's samples.
    input, scene, created
        Where the light field came from, its name, when the result was written (ISO 8601).
    solver, metrics, printer, input_options, job
        Solver name and parameters; the final metrics; the printer profile used; the input
        selection; the job (:class:`layered3d.jobfile.Job`) for ``rerun``.
    extra
        Keys this version does not know (kept, written back).
    """

    display: Display
    geometry: dict | None = None
    views: tuple[int, int] | None = None
    resolution: tuple[int, int] | None = None
    channels: int | None = None
    interpolation: str = "bilinear"
    ray_samples: int = 1
    view_samples: int | None = None
    input: str = ""
    scene: str = ""
    created: str = ""
    solver: dict = field(default_factory=dict)
    metrics: dict = field(default_factory=dict)
    printer: dict | None = None
    input_options: dict | None = None
    job: dict | None = None
    extra: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        """JSON-ready ``result.json``."""
        out: dict = {"schema": RESULT_SCHEMA, "version": RESULT_VERSION,
                     "display": self.display.to_dict()}
        optional = {"geometry": self.geometry,
                    "views": list(self.views) if self.views else None,
                    "resolution": list(self.resolution) if self.resolution else None,
                    "channels": self.channels, "view_samples": self.view_samples,
                    "input_options": self.input_options, "job": self.job}
        out.update({k: v for k, v in optional.items() if v is not None})
        out.update({"interpolation": self.interpolation, "ray_samples": self.ray_samples,
                    "input": self.input, "scene": self.scene, "created": self.created,
                    "solver": self.solver, "metrics": self.metrics, "printer": self.printer})
        return {**self.extra, **out}

    @classmethod
    def from_dict(cls, data: object, source: str = RESULT_FILE) -> ResultRecord:
        """Read ``result.json``'s content; ``ValueError`` naming ``source`` and the key for
        anything malformed, and for a version newer than this layered3d reads."""
        if not isinstance(data, dict):
            raise ValueError(f"{source}: must hold a JSON object")
        version = data.get("version", 1)
        schema = data.get("schema", RESULT_SCHEMA)
        if schema != RESULT_SCHEMA:
            raise ValueError(f"{source}: schema {schema!r} is not a layered3d result")
        if not isinstance(version, int) or isinstance(version, bool) or version < 1:
            raise ValueError(f"{source}: version must be an integer >= 1, got {version!r}")
        if version > RESULT_VERSION:
            raise ValueError(f"{source}: written by a newer layered3d (result version "
                             f"{version}; this one reads up to {RESULT_VERSION}): upgrade "
                             "layered3d to read it")
        if not isinstance(data.get("display"), dict):
            raise ValueError(f"{source}: missing the 'display' table")
        try:
            display = Display.from_dict(data["display"])
        except KeyError as exc:
            raise ValueError(f"{source}: display.{exc.args[0]} is missing") from None
        except (TypeError, ValueError) as exc:
            raise ValueError(f"{source}: invalid display ({exc})") from None
        known = {f for f in cls.__dataclass_fields__ if f != "extra"} | {"schema", "version"}
        channels = data.get("channels")
        if channels is not None and channels not in (1, 3):
            raise ValueError(f"{source}: 'channels' must be 1 or 3, got {channels!r}")
        ray_samples = data.get("ray_samples", 1)
        if not isinstance(ray_samples, int) or isinstance(ray_samples, bool) or ray_samples < 1:
            raise ValueError(f"{source}: 'ray_samples' must be an integer >= 1, got "
                             f"{ray_samples!r}")
        strings = {}
        for key, default in (("interpolation", "bilinear"), ("input", ""), ("scene", ""),
                             ("created", "")):
            value = data.get(key, default)
            if not isinstance(value, str):
                raise ValueError(f"{source}: '{key}' must be a string, got {value!r}")
            strings[key] = value
        return cls(
            display=display, geometry=_table(data.get("geometry"), "geometry", source),
            views=_pair(data.get("views"), "views", source),
            resolution=_pair(data.get("resolution"), "resolution", source),
            channels=channels, ray_samples=ray_samples, view_samples=data.get("view_samples"),
            solver=_table(data.get("solver"), "solver", source) or {},
            metrics=_table(data.get("metrics"), "metrics", source) or {},
            printer=_table(data.get("printer"), "printer", source),
            input_options=_table(data.get("input_options"), "input_options", source),
            job=_table(data.get("job"), "job", source),
            extra={k: v for k, v in data.items() if k not in known}, **strings)


def read_record(path: str | os.PathLike) -> ResultRecord:
    """Read a ``result.json`` file (:meth:`ResultRecord.from_dict`); ``FileNotFoundError``
    when missing, ``ValueError`` naming the file when malformed."""
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"{p}: missing (is {p.parent} a result directory?)")
    try:
        data = json.loads(p.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ValueError(f"{p}: not valid JSON ({exc})") from None
    return ResultRecord.from_dict(data, str(p))


@dataclass(frozen=True)
class StoredLayers:
    """The layers of a result directory and its record (the display they were optimised
    for, and everything else ``result.json`` says)."""

    display: Display
    transmittance: np.ndarray
    record: ResultRecord

    @property
    def meta(self) -> dict:
        """The record as ``result.json`` holds it."""
        return self.record.to_dict()


@dataclass(frozen=True)
class StoredResult:
    """A result directory read back, with the light field geometry."""

    display: Display
    geometry: Geometry
    transmittance: np.ndarray
    record: ResultRecord

    @property
    def meta(self) -> dict:
        """The record as ``result.json`` holds it."""
        return self.record.to_dict()

    @property
    def views(self) -> tuple[int, int]:
        """The record's ``(U, V)`` (:func:`read_result` refuses a result without them)."""
        if self.record.views is None:
            raise ValueError("the result records no 'views'")
        return self.record.views

    @property
    def resolution(self) -> tuple[int, int]:
        """The record's ``(S, T)`` (:func:`read_result` refuses a result without them)."""
        if self.record.resolution is None:
            raise ValueError("the result records no 'resolution'")
        return self.record.resolution


def write_layers(path: str | os.PathLike, transmittance: np.ndarray) -> None:
    """Write ``layers.npz`` (compressed, key ``transmittance``) atomically."""
    buf = io.BytesIO()
    np.savez_compressed(buf, transmittance=np.asarray(transmittance, dtype=np.float32))
    write_bytes(path, buf.getvalue())


def write_result_json(path: str | os.PathLike, record: ResultRecord) -> None:
    """Write ``result.json`` atomically (pretty-printed, no NaN/Inf allowed)."""
    write_json(path, record.to_dict())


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
    record = read_record(meta_path)
    display = record.display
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
    return StoredLayers(display, t, record)


def read_result(directory: str | os.PathLike) -> StoredResult:
    """Read a result directory including its light field geometry (what ``simulate`` needs)."""
    stored = read_layers(directory)
    meta_path = Path(directory) / RESULT_FILE
    if stored.record.geometry is None:
        raise ValueError(f"{meta_path}: missing or invalid 'geometry' (none recorded)")
    try:
        geometry = geometry_from_dict(stored.record.geometry)
    except (KeyError, TypeError, ValueError, AttributeError) as exc:
        raise ValueError(f"{meta_path}: missing or invalid 'geometry' ({exc!r})") from None
    if stored.record.views is None or stored.record.resolution is None:
        raise ValueError(f"{meta_path}: 'views' and 'resolution' are missing (not an optimize "
                         "result?)")
    return StoredResult(stored.display, geometry, stored.transmittance, stored.record)
