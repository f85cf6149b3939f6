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
    message saying so. Keys this version does not know are kept and written back (the format
is read forward-compatibly); known keys are checked (:data:`RECORD_SCHEMA`).
"""

from __future__ import annotations

import os
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from optimize.atomic import atomic_path, write_json
from optimize.display import Display
from optimize.lightfield import Geometry, geometry_from_dict
from optimize.sidecar import Int, List, Schema, Str, Table, read_document, validate
from optimize.validation import require_finite_array

LAYERS_FILE = "layers.npz"
RESULT_FILE = "result.json"
#: ``schema`` of ``result.json``.
RESULT_SCHEMA = "layered3d-result"
#: Version of ``result.json`` written; 1 is every file written before the field existed.
RESULT_VERSION = 2


def _pair() -> List:
    return List(item=Int(min=1), length=2, nullable=True)


#: ``result.json``: read forward-compatibly — keys this version does not know are kept (and
#: written back), a newer version is refused. ``display`` is checked by
#: :meth:`Display.from_dict` (:data:`optimize.display.DISPLAY_SCHEMA`), ``geometry`` by
#: :func:`geometry_from_dict` where it is used.
RECORD_SCHEMA = Schema(
    {
        "display": Table(required=True),
        "geometry": Table(nullable=True),
        "views": _pair(),
        "resolution": _pair(),
        "channels": Int(choices=(1, 3), nullable=True),
        "interpolation": Str(default="bilinear"),
        "ray_samples": Int(min=1, default=1),
        "view_samples": Int(min=1, nullable=True),
        "input": Str(default=""),
        "scene": Str(default=""),
        "created": Str(default=""),
        "solver": Table(nullable=True),
        "metrics": Table(nullable=True),
        "printer": Table(nullable=True),
        "input_options": Table(nullable=True),
        "job": Table(nullable=True),
    },
    what="layered3d result", format=RESULT_SCHEMA, format_key="schema", format_required=False,
    version=RESULT_VERSION, unknown="keep")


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
        d = validate(data, RECORD_SCHEMA, source)
        display = Display.from_dict(d["display"], source, "display")
        views, resolution = d.get("views"), d.get("resolution")
        return cls(
            display=display, geometry=d.get("geometry"),
            views=None if views is None else (views[0], views[1]),
            resolution=None if resolution is None else (resolution[0], resolution[1]),
            channels=d.get("channels"), interpolation=d["interpolation"],
            ray_samples=d["ray_samples"], view_samples=d.get("view_samples"),
            input=d["input"], scene=d["scene"], created=d["created"],
            solver=d.get("solver") or {}, metrics=d.get("metrics") or {},
            printer=d.get("printer"), input_options=d.get("input_options"), job=d.get("job"),
            extra={k: v for k, v in d.items() if k not in RECORD_SCHEMA.keys})


def read_record(path: str | os.PathLike) -> ResultRecord:
    """Read a ``result.json`` file (:meth:`ResultRecord.from_dict`); ``FileNotFoundError``
    when missing, ``ValueError`` naming the file when malformed."""
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"{p}: missing (is {p.parent} a result directory?)")
    return ResultRecord.from_dict(read_document(p, "json"), str(p))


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
    """Write ``layers.npz`` (compressed, key ``transmittance``) atomically, compressed
    straight into the file (no copy of the layers in memory)."""
    with atomic_path(path) as tmp, open(tmp, "wb") as fh:
        np.savez_compressed(fh, transmittance=np.asarray(transmittance, dtype=np.float32))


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
