"""The display: a stack of attenuation layers in front of a uniform backlight."""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np

from optimize.validation import require_finite, require_int_at_least, require_positive


@dataclass(frozen=True)
class Display:
    """A Layered 3D display: ``layers`` masks of ``rows × cols`` pixels each.

    Coordinates are millimetres. ``z`` grows toward the viewer and is 0 at the display's
    mid-plane; the backlight lies behind layer 0, so layer 0 has the smallest ``z``.
    Lateral coordinates: ``x`` to the right, ``y`` downward (image row order), both 0 at the
    centre of the layers.

    Parameters
    ----------
    layers
        Number of layers, at least 1.
    rows, cols
        Layer resolution in pixels (vertical, horizontal).
    height_mm, width_mm
        Physical size of every layer.
    thickness_mm
        Distance from layer 0 to the last layer (> 0).
    min_transmission
        Darkest transmittance a layer pixel can take, in (0, 1).
    depths_mm
        Optional explicit ``z`` of every layer (strictly increasing); default evenly spaced
        over ``[-thickness/2, thickness/2]`` (a single layer sits at 0); after construction
        it always holds the depths.
    image_plane_mm
        ``z`` of the light field's image plane; default 0, the display's mid-plane.
    """

    layers: int
    rows: int
    cols: int
    height_mm: float
    width_mm: float
    thickness_mm: float
    min_transmission: float = 0.01
    depths_mm: tuple[float, ...] | None = None
    image_plane_mm: float = 0.0

    def __post_init__(self) -> None:
        require_int_at_least("layers", self.layers, 1)
        require_int_at_least("rows", self.rows, 1)
        require_int_at_least("cols", self.cols, 1)
        require_positive("height_mm", self.height_mm)
        require_positive("width_mm", self.width_mm)
        require_positive("thickness_mm", self.thickness_mm)
        require_finite("image_plane_mm", self.image_plane_mm)
        t = self.min_transmission
        if not (isinstance(t, int | float) and math.isfinite(t) and 0.0 < t < 1.0):
            raise ValueError(f"min_transmission must lie in (0, 1), got {t!r}")
        if self.depths_mm is None:
            if self.layers == 1:
                z = (0.0,)
            else:
                h = float(self.thickness_mm)
                z = tuple(-h / 2 + n * h / (self.layers - 1) for n in range(self.layers))
        else:
            z = tuple(float(v) for v in self.depths_mm)
            if len(z) != self.layers:
                raise ValueError(
                    f"depths_mm has {len(z)} entries but the display has {self.layers} layers"
                )
            if not all(math.isfinite(v) for v in z):
                raise ValueError(f"depths_mm must be finite, got {z}")
            if any(b <= a for a, b in itertools.pairwise(z)):
                raise ValueError(f"depths_mm must increase strictly (back to front), got {z}")
        object.__setattr__(self, "depths_mm", z)

    @property
    def layer_z(self) -> np.ndarray:
        """``z`` of every layer in mm (float64, back to front)."""
        return np.asarray(self.depths_mm, dtype=np.float64)

    @property
    def pixel_pitch_mm(self) -> tuple[float, float]:
        """Pixel size (vertical, horizontal) in mm."""
        return self.height_mm / self.rows, self.width_mm / self.cols

    @property
    def max_absorbance(self) -> float:
        """Upper bound of a layer pixel's absorbance, ``-log(min_transmission)``."""
        return -math.log(self.min_transmission)

    @property
    def unknowns(self) -> int:
        """Layer pixels per channel (``layers × rows × cols``)."""
        return self.layers * self.rows * self.cols

    def to_dict(self) -> dict:
        """JSON-ready description (used in ``result.json``)."""
        return {
            "layers": self.layers,
            "resolution_px": [self.rows, self.cols],
            "layer_size_mm": [self.height_mm, self.width_mm],
            "thickness_mm": self.thickness_mm,
            "layer_z_mm": list(self.depths_mm),
            "min_transmission": self.min_transmission,
            "image_plane_mm": self.image_plane_mm,
        }

    @classmethod
    def from_dict(cls, d: dict) -> Display:
        """Inverse of :meth:`to_dict`."""
        rows, cols = d["resolution_px"]
        height, width = d["layer_size_mm"]
        return cls(
            layers=int(d["layers"]),
            rows=int(rows),
            cols=int(cols),
            height_mm=float(height),
            width_mm=float(width),
            thickness_mm=float(d["thickness_mm"]),
            min_transmission=float(d["min_transmission"]),
            depths_mm=tuple(float(z) for z in d["layer_z_mm"]),
            image_plane_mm=float(d.get("image_plane_mm", 0.0)),
        )
