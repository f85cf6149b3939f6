"""The display: a stack of attenuation layers in front of a uniform backlight."""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, replace

import numpy as np

from optimize.poses import LayerPose, normalised
from optimize.sidecar import Float, Int, List, Schema, Str, Table, validate
from optimize.stack import STACK_SCHEMA, Stack
from optimize.validation import require_finite, require_int_at_least, require_positive

#: How ``image_plane_mm`` is meant (recorded in ``result.json``): a plane in air coordinates
#: that the light field's straight air rays cross (see :class:`Display`).
IMAGE_PLANE_CONVENTION = "air"


#: The ``display`` table of ``result.json`` (:meth:`Display.to_dict`): unknown keys are refused
#: (a key that changes the geometry must not be passed over).
DISPLAY_SCHEMA = Schema(
    {
        "layers": Int(min=1, required=True),
        "resolution_px": List(item=Int(min=1), length=2, required=True),
        "layer_size_mm": List(item=Float(min=0, min_open=True), length=2, required=True),
        "thickness_mm": Float(min=0, required=True),
        "layer_z_mm": List(item=Float(), required=True),
        "min_transmission": Float(required=True),
        "image_plane_mm": Float(default=0.0),
        "image_plane_convention": Str(choices=(IMAGE_PLANE_CONVENTION,)),
        "stack": Table(schema=STACK_SCHEMA, nullable=True),
        "poses": List(item=Table(schema=Schema({
            "dx_mm": Float(required=True), "dy_mm": Float(required=True),
            "rotation_deg": Float(required=True), "scale_pct": Float(min=-50, min_open=True,
                                                                    required=True)},
            what="layer pose"))),
    },
    what="display table")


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
        ``z`` of the light field's image plane **in air coordinates**: the light field's rays
        are straight lines in air (camera point or direction, and the point ``s`` where the
        line crosses the plane ``z = image_plane_mm``); inside a refracting stack they bend,
        but the plane is where their straight air extension crosses it. ``z`` is measured from
        the layers' physical mid-plane, toward the viewer positive. Default (``None``): the
        stack's apparent (paraxial) mid-plane, :attr:`apparent_mid_plane_mm`, so that content
        with no disparity appears centred in the display; without glass that is the physical
        mid-plane, 0. After construction it always holds the value.
    stack
        Optional :class:`optimize.stack.Stack`: the cover, gaps and back slab with their
        refractive indices. ``None`` (default) is air everywhere and changes nothing. With a
        stack, ``layers`` must equal ``stack.layers``, ``thickness_mm`` the sum of the gaps
        (:attr:`Stack.thickness_mm`), and the layer depths follow from the gaps (physical
        ``z``, centred on 0) unless ``depths_mm`` gives the same ones. The per-axis ray tables
        then use the paraxial optical depths (:attr:`optical_layer_z`); the exact trace
        (:mod:`optimize.refraction`) serves the exact model of the projectors.
    poses
        Optional in-plane pose of every layer as assembled (:class:`optimize.poses.LayerPose`:
        offset, rotation about the mask centre, scale; the conventions of
        ``check-alignment``). Every projector, the simulation and the as-printed model read
        the layers at their poses. ``None`` (default), or poses that are all the identity
        (stored as ``None``), is the stack as designed.
    """

    layers: int
    rows: int
    cols: int
    height_mm: float
    width_mm: float
    thickness_mm: float
    min_transmission: float = 0.01
    depths_mm: tuple[float, ...] | None = None
    image_plane_mm: float | None = None
    stack: Stack | None = None
    poses: tuple[LayerPose, ...] | None = None

    def __post_init__(self) -> None:
        require_int_at_least("layers", self.layers, 1)
        require_int_at_least("rows", self.rows, 1)
        require_int_at_least("cols", self.cols, 1)
        require_positive("height_mm", self.height_mm)
        require_positive("width_mm", self.width_mm)
        require_positive("thickness_mm", self.thickness_mm)
        t = self.min_transmission
        if not (isinstance(t, int | float) and math.isfinite(t) and 0.0 < t < 1.0):
            raise ValueError(f"min_transmission must lie in (0, 1), got {t!r}")
        if self.stack is not None:
            self._check_stack()
        if self.depths_mm is None and self.stack is not None:
            z = self.stack.layer_depths()
        elif self.depths_mm is None:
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
            if self.stack is not None:
                gaps = np.diff(np.asarray(z))
                want = np.asarray([g.thickness_mm for g in self.stack.gaps])
                if not np.allclose(gaps, want, rtol=0.0, atol=1e-9):
                    raise ValueError(f"depths_mm {z} do not match the stack's gaps {tuple(want)}")
        object.__setattr__(self, "depths_mm", z)
        object.__setattr__(self, "poses", normalised(self.poses, self.layers))
        if self.image_plane_mm is None:
            object.__setattr__(self, "image_plane_mm", self.apparent_mid_plane_mm)
        else:
            object.__setattr__(self, "image_plane_mm",
                               require_finite("image_plane_mm", self.image_plane_mm))

    def _check_stack(self) -> None:
        st = self.stack
        if not isinstance(st, Stack):
            raise ValueError(f"stack must be an optimize.stack.Stack, got {st!r}")
        if st.layers != self.layers:
            raise ValueError(f"stack holds {st.layers} layers ({len(st.gaps)} gaps) but the "
                             f"display has {self.layers}")
        if self.layers > 1 and abs(st.thickness_mm - self.thickness_mm) > 1e-9:
            raise ValueError(f"thickness_mm {self.thickness_mm} must equal the sum of the "
                             f"stack's gaps, {st.thickness_mm} mm")

    @property
    def resolved_depths_mm(self) -> tuple[float, ...]:
        """:attr:`depths_mm` as set by construction (never ``None`` on a constructed display)."""
        if self.depths_mm is None:
            raise RuntimeError("Display.depths_mm is unset: the display was not constructed normally")
        return self.depths_mm

    @property
    def resolved_image_plane_mm(self) -> float:
        """:attr:`image_plane_mm` as set by construction (never ``None`` on a constructed
        display)."""
        if self.image_plane_mm is None:
            raise RuntimeError("Display.image_plane_mm is unset: the display was not constructed "
                               "normally")
        return self.image_plane_mm

    @property
    def rotated(self) -> bool:
        """``True`` if some layer's pose rotates it (its layer is not separable per axis)."""
        return self.poses is not None and any(p.rotated for p in self.poses)

    @property
    def refracting(self) -> bool:
        """``True`` if a stack with some index other than 1 is set."""
        return self.stack is not None and not self.stack.is_air

    def optical_z(self, z: np.ndarray | float) -> np.ndarray:
        """Paraxial optical depth of physical depths ``z`` (identity without a stack)."""
        if self.stack is None:
            return np.asarray(z, dtype=np.float64)
        return self.stack.optical_z(z, self.resolved_depths_mm)

    @property
    def optical_layer_z(self) -> np.ndarray:
        """Paraxial optical ``z`` of every layer (each gap counts ``d / n``); see
        :meth:`optimize.stack.Stack.optical_z`. Equal to :attr:`layer_z` without a stack."""
        return self.optical_z(self.layer_z)

    @property
    def apparent_mid_plane_mm(self) -> float:
        """Air-coordinate ``z`` of the stack's apparent mid-plane: halfway between where the
        back and the front layer appear from the viewer's side (paraxially, each slab an air
        gap of ``d / n``). The physical mid-plane, 0, without a refracting stack."""
        if not self.refracting:
            return 0.0
        z = self.optical_layer_z
        return float(0.5 * (z[0] + z[-1]))

    @property
    def image_plane_is_default(self) -> bool:
        """``True`` if the image plane is the apparent mid-plane (the default)."""
        return abs(self.resolved_image_plane_mm - self.apparent_mid_plane_mm) <= 1e-9

    def image_plane_reason(self) -> str:
        """Why the image plane lies where it does, in words (without its ``z``)."""
        if not self.refracting:
            return ("the display's mid-plane (default)" if self.image_plane_is_default
                    else "given (the display's mid-plane is z = 0)")
        app = self.apparent_mid_plane_mm
        rays = (f"the light field's rays are straight in air to the front surface "
                f"(z = {self.front_surface_mm:+.4g} mm), then refract")
        if self.image_plane_is_default:
            return (f"the stack's apparent mid-plane (default), where the glass makes the "
                    f"layers' physical mid-plane appear; {rays}")
        z_s = self.resolved_image_plane_mm
        side = "behind" if z_s < app else "in front of"
        return (f"given, {abs(z_s - app):.4g} mm {side} the stack's apparent "
                f"mid-plane (z = {app:+.4g} mm); {rays}")

    def image_plane_description(self) -> str:
        """Where the light field's image plane lies and why, in one sentence."""
        return (f"z = {self.image_plane_mm:+.4g} mm in air coordinates (from the layers' physical "
                f"mid-plane): {self.image_plane_reason()}")

    @property
    def front_surface_mm(self) -> float:
        """``z`` of the stack's front surface (front layer plus cover; the front layer
        without a stack)."""
        cover = self.stack.cover.thickness_mm if self.stack is not None else 0.0
        return float(self.resolved_depths_mm[-1]) + cover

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
            "layer_z_mm": list(self.resolved_depths_mm),
            "min_transmission": self.min_transmission,
            "image_plane_mm": self.image_plane_mm,
            "image_plane_convention": IMAGE_PLANE_CONVENTION,
            **({"stack": self.stack.to_dict()} if self.stack is not None else {}),
            **({"poses": [p.to_dict() for p in self.poses]} if self.poses is not None else {}),
        }

    @classmethod
    def from_dict(cls, d: object, source: str = "display", path: str = "") -> Display:
        """Inverse of :meth:`to_dict` (checked against :data:`DISPLAY_SCHEMA`).

        A description written before the air-coordinate convention (no
        ``image_plane_convention`` key) gave the image plane as a *physical* depth that the
        refracted rays passed through; with a refracting stack it is converted to the air
        coordinate of the same plane as the glass shows it (its paraxial apparent depth), which
        is exactly what the paraxial model of those results assumed.

        A malformed table raises ``ValueError`` naming ``source`` (the file) and the key, under
        ``path`` (where the table sits in the file, e.g. ``"display"``).
        """
        c = validate(d, DISPLAY_SCHEMA, source, path=path)
        pre = f"{path}." if path else ""
        rows, cols = c["resolution_px"]
        height, width = c["layer_size_mm"]
        convention = c.get("image_plane_convention")
        stack = Stack.from_dict(c["stack"], source, f"{pre}stack") if c.get("stack") else None
        poses = (None if c.get("poses") is None
                 else tuple(LayerPose.from_dict(p) for p in c["poses"]))
        try:
            display = cls(layers=c["layers"], rows=rows, cols=cols, height_mm=height,
                          width_mm=width, thickness_mm=c["thickness_mm"],
                          min_transmission=c["min_transmission"],
                          depths_mm=tuple(c["layer_z_mm"]), image_plane_mm=c["image_plane_mm"],
                          stack=stack, poses=poses)
        except ValueError as exc:
            raise ValueError(f"{source}: invalid {path or 'display'} ({exc})") from None
        if convention is None and display.refracting:
            old = c["image_plane_mm"]
            display = replace(display, image_plane_mm=float(display.optical_z(old)))
        return display
