"""Arrays: ``.npy`` (memory-mapped, read a window at a time) and ``.npz``, shape
``(U, V, S, T[, C])``, float values in [0, 1], linear; geometry in a JSON sidecar.

The sidecar of ``lf.npz`` is ``lf.json``::

    {"layered3d_light_field": 1, "shape": [U, V, S, T, C],
     "geometry": {... PerspectiveGeometry / ObliqueGeometry.to_dict() ...},
     "source": "where the light field came from", "geometry_source": "..."}

Read through :mod:`optimize.sidecar`: unknown keys, a newer version and NaN are rejected.
:func:`write_npz` writes any light field this way (bit-exact: float32 stored uncompressed), so
a converted light field loads again with its geometry.
"""

from __future__ import annotations

import os
from functools import cached_property
from pathlib import Path

import numpy as np

from optimize.atomic import atomic_path, write_json
from optimize.formats.lazy import GeometryHint, LazyLightField
from optimize.lightfield import LightField, geometry_from_dict
from optimize.sidecar import Int, List, Schema, SidecarError, Str, Table, load

SIDECAR_VERSION = 1


def sidecar_path(path: str | os.PathLike) -> Path:
    """``lf.npz`` → ``lf.json``."""
    return Path(path).with_suffix(".json")


class ArraySource:
    """Views sliced from an array (a read-only memory map for ``.npy``)."""

    def __init__(self, array: np.ndarray, name: str) -> None:
        if array.ndim == 4:
            array = array[..., None]
        if array.ndim != 5:
            raise ValueError(f"{name}: array must have shape (U, V, S, T[, C]), got {array.shape}")
        if not np.issubdtype(array.dtype, np.floating):
            raise ValueError(f"{name}: array must be floating point in [0, 1], "
                             f"got dtype {array.dtype}")
        if array.shape[4] not in (1, 3):
            raise ValueError(f"{name}: light field must have 1 or 3 channels, got {array.shape[4]}")
        if min(array.shape) < 1:
            raise ValueError(f"{name}: light field has an empty axis, shape {array.shape}")
        self.array: np.ndarray | None = array
        self.views = array.shape[:2]
        self.resolution = array.shape[2:4]
        self.channels = array.shape[4]

    def _held(self) -> np.ndarray:
        """The array the views are sliced from (a subclass that reads its file keeps none)."""
        if self.array is None:
            raise RuntimeError(f"{type(self).__name__} keeps no array: it reads from its file")
        return self.array

    @cached_property
    def stored_format(self) -> str:
        """dtype of the array."""
        return str(self._held().dtype)

    def read(self, u_idx: np.ndarray, v_idx: np.ndarray, rows: slice, cols: slice) -> np.ndarray:
        """Copy the window of each selected view (touching only those bytes of a memory map)."""
        h = len(range(*rows.indices(self.resolution[0])))
        w = len(range(*cols.indices(self.resolution[1])))
        out = np.empty((len(u_idx), len(v_idx), h, w, self.channels), np.float32)
        held = self._held()
        for a, i in enumerate(u_idx):
            for b, j in enumerate(v_idx):
                out[a, b] = held[int(i), int(j), rows, cols]
        return out


class NpyFileSource(ArraySource):
    """A C-ordered ``.npy`` read by positioned file reads: a window of every view costs only
    its own bytes of RAM (a memory map would also keep the pages it faults in — and the
    kernel's read-around — resident, several times the window)."""

    def __init__(self, path: Path, mapped: np.memmap) -> None:
        super().__init__(mapped, str(path))
        self.path = path
        self.offset = int(mapped.offset)
        self.dtype = mapped.dtype
        self.array = None  # not kept: reads go through the file

    @cached_property
    def stored_format(self) -> str:
        """dtype of the array."""
        return str(self.dtype)

    def read(self, u_idx: np.ndarray, v_idx: np.ndarray, rows: slice, cols: slice) -> np.ndarray:
        """Read the window of each selected view row segment by row segment."""
        s, t = self.resolution
        c = self.channels
        r0, r1, _ = rows.indices(s)
        c0, c1, _ = cols.indices(t)
        h, w = r1 - r0, c1 - c0
        item = self.dtype.itemsize
        out = np.empty((len(u_idx), len(v_idx), h, w, c), np.float32)
        full_rows = c0 == 0 and c1 == t
        direct = full_rows and self.dtype == np.dtype(np.float32)  # read into ``out`` itself
        buf = None if direct else np.empty((h, w, c) if full_rows else (w, c), dtype=self.dtype)
        with self.path.open("rb", buffering=0) as fh:
            fd = fh.fileno()
            for a, i in enumerate(u_idx):
                for b, j in enumerate(v_idx):
                    view_start = self.offset + (int(i) * self.views[1] + int(j)) * s * t * c * item
                    if buf is None:
                        _read_exact(fd, out[a, b], view_start + r0 * t * c * item, self.path)
                        continue
                    if full_rows:
                        _read_exact(fd, buf, view_start + r0 * t * c * item, self.path)
                        out[a, b] = buf
                        continue
                    for r in range(h):
                        _read_exact(fd, buf, view_start + ((r0 + r) * t + c0) * c * item, self.path)
                        out[a, b, r] = buf
        return out


def _read_exact(fd: int, buf: np.ndarray, offset: int, path: Path) -> None:
    # numpy's stub declares ndarray.__buffer__ only for Python >= 3.12 (ndarray has it)
    n = os.preadv(fd, [memoryview(buf).cast("B")], offset)  # type: ignore[arg-type]
    if n != buf.nbytes:
        raise ValueError(f"{path}: file is truncated (read {n} of {buf.nbytes} bytes at {offset})")


#: The sidecar: unknown keys are refused; ``layered3d_light_field`` is both the tag and the
#: version. ``geometry`` is checked by :func:`geometry_from_dict`.
SIDECAR_SCHEMA = Schema(
    {
        "shape": List(item=Int(min=1), length=5),
        "geometry": Table(),
        "source": Str(),
        "geometry_source": Str(),
    },
    what="layered3d light field sidecar", version=SIDECAR_VERSION,
    version_key="layered3d_light_field", version_required=True)


def _read_sidecar(path: Path, shape: tuple[int, ...]) -> GeometryHint | None:
    side = sidecar_path(path)
    if not side.is_file():
        return None
    meta = load(side, SIDECAR_SCHEMA)
    if "shape" in meta and tuple(meta["shape"]) != tuple(shape):
        raise SidecarError(f"{side}: says shape {meta['shape']} but {path.name} holds "
                           f"{list(shape)}")
    if "geometry" not in meta:
        return None
    try:
        geometry_from_dict(meta["geometry"])
    except (KeyError, TypeError, ValueError) as exc:
        raise SidecarError(f"{side}: invalid geometry ({exc})") from None
    return GeometryHint(meta["geometry"], source=str(side))


def open_array(path: Path) -> LazyLightField:
    """Open ``.npy`` (memory-mapped) or ``.npz`` (one array, or the one named ``lightfield``)."""
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such file")
    npy = path.suffix.lower() == ".npy"
    try:
        loaded = np.load(path, allow_pickle=False, mmap_mode="r" if npy else None)
    except ValueError as exc:
        raise ValueError(f"{path}: not a plain numeric array ({exc})") from None
    except Exception as exc:
        raise ValueError(f"{path}: cannot read array ({exc.__class__.__name__}: {exc})") from None
    if isinstance(loaded, np.lib.npyio.NpzFile):
        with loaded:
            keys = list(loaded.keys())
            key: str | None = next((k for k in ("lightfield", "light_field") if k in keys), None)
            if key is None:
                if len(keys) != 1:
                    raise ValueError(f"{path}: holds arrays {keys}; "
                                     "name the light field 'lightfield'")
                key = keys[0]
            try:
                arr = loaded[key]
            except ValueError as exc:
                raise ValueError(f"{path}: not a plain numeric array ({exc})") from None
            except Exception as exc:
                raise ValueError(f"{path}: cannot read array {key!r} "
                                 f"({exc.__class__.__name__}: {exc})") from None
    else:
        arr = loaded
    if npy and isinstance(arr, np.memmap) and arr.flags.c_contiguous and hasattr(os, "preadv"):
        source: ArraySource = NpyFileSource(path, arr)
    else:
        source = ArraySource(arr, str(path))
    shape = (*source.views, *source.resolution, source.channels)
    hint = _read_sidecar(path, shape)
    return LazyLightField(source, name=str(path), format="array", hint=hint,
                          details={"memory_mapped": npy})


def write_npz(path: str | os.PathLike, lf: LightField, source: str | None = None,
              geometry_source: str | None = None) -> Path:
    """Write ``lf`` to ``path`` (``.npz``, key ``lightfield``) and its geometry to the sidecar.

    Both files are written atomically; returns the sidecar's path.
    """
    p = Path(path)
    if p.suffix.lower() != ".npz":
        raise ValueError(f"{p}: light fields are written as .npz")
    with atomic_path(p) as tmp:
        np.savez(tmp, lightfield=lf.data)
    meta = {"layered3d_light_field": SIDECAR_VERSION, "shape": list(lf.data.shape),
            "geometry": lf.geometry.to_dict(), "source": source or lf.name}
    if geometry_source:
        meta["geometry_source"] = geometry_source
    side = sidecar_path(p)
    write_json(side, meta)
    return side
