"""The closed loop (issue 18): solve the display for the stack as it was actually built.

``layered3d optimize … --poses alignment.json --fixed 1,2 --from RESULT`` puts every layer at
its measured pose (:mod:`optimize.poses`) and keeps the listed layers as RESULT printed them
(their masks; with ``--printer`` the solver's model spreads them by the ink as it does every
layer), while the others are solved anew around them (:attr:`optimize.problem.Problem.
fixed_layers`: every solver's step and clamp leave them as they are).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from layered3d.errors import UsageError, UserError
from layered3d.spec import AssemblySpec
from optimize.as_printed import PrintModel, as_printed_columns, printed_layers
from optimize.display import Display
from optimize.lightfield import LightField
from optimize.metrics import psnr_from_mse
from optimize.poses import LayerPose, PoseFile, load_poses, parse_layers
from optimize.resultdir import read_result

#: Largest difference (mm) between RESULT's and the new display's layer size and depths.
MATCH_TOLERANCE_MM = 1e-6


@dataclass(frozen=True)
class FixedLayers:
    """Layers kept as printed.

    Attributes
    ----------
    layers
        0-based indices (1 = nearest the backlight in what people read).
    transmittance
        RESULT's masks, all layers ``(N, H, W, C)`` float32 (only ``layers`` are used).
    source
        The result folder they come from.
    display
        RESULT's display (its poses included): the stack it was designed for.
    """

    layers: tuple[int, ...]
    transmittance: np.ndarray
    source: str
    display: Display | None = None

    def absorbance(self, channels: int) -> np.ndarray:
        """``−log t`` of the masks with ``channels`` channels (a grey result repeated; an RGB
        result of equal channels for a grey solve), ``(N, H, W, channels)`` float32."""
        t = self.transmittance
        if t.shape[3] != channels:
            if t.shape[3] == 1:
                t = np.repeat(t, channels, axis=3)
            elif channels == 1 and np.ptp(t[list(self.layers)], axis=3).max() <= 1e-6:
                t = t[..., :1]
            else:
                raise UserError(f"--from {self.source}: its masks have {t.shape[3]} channels "
                                f"but this solve has {channels}; re-solve a scene of the same "
                                "colours")
        return (-np.log(np.clip(t, 1e-30, 1.0))).astype(np.float32)

    def describe(self) -> str:
        """``"layers 1, 2 kept as printed (from RESULT)"``."""
        names = ", ".join(str(n + 1) for n in self.layers)
        return f"layer{'s' * (len(self.layers) > 1)} {names} kept as printed (from {self.source})"

    def compared(self, display: Display, lf: LightField, model: PrintModel,
                 resolved_db: float) -> dict:
        """The PSNR (as printed, against ``lf``) of RESULT's masks on the stack they were
        designed for and on the stack as assembled (``display``: the poses), beside the
        re-solve's ``resolved_db``, and the share of the loss recovered; ``{}`` when RESULT's
        display is not known. The entries of ``metrics.json``'s ``closed_loop``."""
        if self.display is None:
            return {}
        t = self.transmittance
        designed = psnr_from_mse(_printed_mse(self.display, t, lf, model))
        built = psnr_from_mse(_printed_mse(display, t, lf, model))
        out = {"psnr_design_db": round(designed, 3), "psnr_assembled_db": round(built, 3),
               "psnr_resolved_db": round(resolved_db, 3)}
        if designed - built > 1e-3:  # a loss to recover
            out["recovery_pct"] = round(100 * (resolved_db - built) / (designed - built), 1)
        return out


@dataclass(frozen=True)
class Assembly:
    """The display as built, the layers kept, and the record of both (``metrics.json``)."""

    display: Display
    fixed: FixedLayers | None
    notes: tuple[str, ...]
    record: dict


def _check_same_display(display: Display, other: Display, source: str) -> None:
    """Refuse a RESULT whose layers are not the new display's (count, pixels, size, depths,
    minimum transmission)."""
    problems = []
    if other.layers != display.layers:
        problems.append(f"{other.layers} layers, not {display.layers}")
    if (other.rows, other.cols) != (display.rows, display.cols):
        problems.append(f"{other.rows}×{other.cols} px layers, not {display.rows}×{display.cols}")
    if max(abs(other.height_mm - display.height_mm),
           abs(other.width_mm - display.width_mm)) > MATCH_TOLERANCE_MM:
        problems.append(f"{other.height_mm:g} × {other.width_mm:g} mm layers, not "
                        f"{display.height_mm:g} × {display.width_mm:g} mm")
    elif other.layers == display.layers and np.abs(other.layer_z - display.layer_z).max() > \
            MATCH_TOLERANCE_MM:
        problems.append(f"layers at z = {list(other.resolved_depths_mm)} mm, not "
                        f"{list(display.resolved_depths_mm)}")
    if abs(other.min_transmission - display.min_transmission) > 1e-9:
        problems.append(f"minimum transmission {other.min_transmission:g}, not "
                        f"{display.min_transmission:g} (pass --min-transmission "
                        f"{other.min_transmission:g})")
    if problems:
        raise UserError(f"--from {source}: its display does not match this solve's: "
                        f"{'; '.join(problems)}; re-solve with the display options RESULT was "
                        "solved with")


def pose_file(path: str, display: Display) -> PoseFile:
    """The poses of ``path`` for ``display`` (:func:`optimize.poses.load_poses`); a missing or
    bad file is a :class:`UserError` naming it and the cause (``--poses`` of ``optimize`` and
    ``simulate``)."""
    try:
        return load_poses(path, display)
    except FileNotFoundError:
        raise UserError(f"--poses {path}: no such file") from None
    except ValueError as exc:
        raise UserError(f"--poses: {exc}") from None


def pose_record(path: str, poses: tuple[LayerPose, ...] | None) -> dict:
    """What ``result.json`` and ``simulate.json`` record of a ``--poses`` file: the file and
    every layer's pose."""
    return {"file": str(path), "layers": [p.to_dict() for p in poses or ()]}


def assembled(spec: AssemblySpec, display: Display) -> Assembly:
    """The display of ``spec``'s stack as built and the layers it keeps (see the module
    docstring); ``display`` is the one the options describe.

    Raises
    ------
    UserError
        A pose file or RESULT that does not fit (naming it and the cause), every layer fixed.
    """
    notes: list[str] = []
    record: dict = {}
    if spec.poses is not None:
        found = pose_file(spec.poses, display)
        display = replace(display, poses=found.poses)
        notes.extend(found.notes)
        record["poses"] = pose_record(spec.poses, found.poses)
        for n in found.measured:
            notes.append(f"layer {n + 1} at its measured pose: {found.poses[n].describe()}")
    fixed = None
    if spec.fixed is not None and spec.from_result is not None:
        try:
            layers = parse_layers(spec.fixed, display.layers)
        except ValueError as exc:
            raise UsageError(str(exc)) from None
        if len(layers) == display.layers:
            raise UsageError(f"--fixed {spec.fixed}: every layer is fixed, nothing is left to "
                             "solve (name the layers already printed, e.g. --fixed 1,2)")
        try:
            stored = read_result(spec.from_result)
        except (OSError, ValueError) as exc:
            raise UserError(f"--from {spec.from_result}: {exc}") from None
        _check_same_display(display, stored.display, spec.from_result)
        fixed = FixedLayers(layers, np.asarray(stored.transmittance, np.float32),
                            spec.from_result, stored.display)
        notes.append(fixed.describe())
        record["fixed"] = [n + 1 for n in layers]
        record["from"] = spec.from_result
    return Assembly(display, fixed, tuple(notes), record)


def _printed_mse(display: Display, transmittance: np.ndarray, lf: LightField,
                 model: PrintModel) -> float:
    """Mean squared error of ``transmittance`` as printed on ``display`` against ``lf`` (a block
    of view columns at a time; a grey print against a colour input counts in every channel)."""
    printed = printed_layers(display, transmittance, model)
    total = 0.0
    for cols, block in as_printed_columns(printed, lf.geometry, lf.views, lf.resolution,
                                          model.view_samples):
        ref = lf.data[:, cols]
        if block.shape[-1] != ref.shape[-1]:
            block = np.broadcast_to(block[..., :1], ref.shape)
        total += float(np.sum(np.square(block - ref, dtype=np.float64)))
    return total / lf.data.size

