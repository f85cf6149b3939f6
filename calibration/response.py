"""The printer's response as reached in the assembled stack, from registered photos of it.

A photo of the lit stack, registered to the simulated view (:mod:`calibration.compare`), shows
``g(x, y) · Π_s f(t_s(x, y))`` at every display pixel: ``t_s`` the transmittance requested of
sheet ``s`` (the optimised layer, ``sqrt`` of it per sheet with double printing) where the
pixel's ray crosses that sheet, ``f`` the printer's actual response (printed transmittance
for a requested one, relative to the unprinted film) and ``g`` the camera's exposure, white
level and vignetting (a smooth field, as :func:`calibration.compare.fit_gain` fits it). With
one printer for every sheet, ``f`` is common to all sheets, and in log it is linear::

    log p = Σ_j b_j B_j(x, y) + Σ_s log f(t_s)

``log f`` is piecewise linear in ``log t`` between knots spread over the requested range
(``log f(1) = 0``, monotone: the knot steps are bounded ≥ 0), ``log g`` quadratic in x, y per
photo; both are fitted together by bounded least squares over the photo pixels, each
weighted by the pixel's value (so the residual is ≈ the linear-light error) and robustly
(Huber, then Tukey's biweight: occluded, specular, dusty and edge pixels drop out).

Identifiability (what photos of the stack can and cannot tell):

* only the *shape* of ``f`` relative to clear film: a uniform haze of the film, ``c · f``, is
  a change of exposure ``c^N`` and is absorbed by ``g`` — the curve is normalised so that
  ``f(1) = 1``, as the profile's tone curves are;
* only where sheets were asked for it: outside the requested range (the darkest requests the
  photos saw, and above the brightest) the curve is extrapolated (a power law from the
  nearest segment), and the report says so;
* one response for all sheets: a printer whose sheets differ (another ink load, media batch)
  gives their geometric mean here; separate per-sheet curves are only identified up to a
  constant each, and need photos from several angles to decorrelate the sheets;
* a quadratic gain field absorbs any low-frequency content of the masks' product; masks with
  only such content give no curve (refused: no dynamic range).

The uncertainty is a block bootstrap over 64 × 64 px tiles of the photos (neighbouring
pixels' residuals are correlated, so a per-pixel standard error would be far too small).
"""

from __future__ import annotations

import datetime as _dt
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace

import cv2
import numpy as np
from scipy.optimize import lsq_linear

from calibration.camera import CameraModel
from calibration.compare import Comparison, gain_basis, undistort_photo
from calibration.errors import CalibrationError
from calibration.geometry import Misalignment, Pose
from calibration.render import render_view, stack_textures, texture_resolution
from calibration.stack_layout import StackLayout
from fab.profile import RGB, PrinterProfile, ToneCurve

#: Fewest usable photo pixels (all photos together) a fit accepts.
MIN_PIXELS = 2000
#: Largest share of display pixels at the top code value before a photo counts as saturated.
MAX_SATURATED = 0.2
#: Smallest ratio of bright to dark requested transmittance (5th to 95th percentile).
MIN_RANGE = 1.5
#: Pixels darker than this share of the photo's bright level are too noisy for the log.
DARK_FLOOR = 0.01
#: Most pixels per photo used in the fit (a random, seeded subset).
MAX_PIXELS_PER_PHOTO = 60000
#: Knots of each channel's curve.
KNOTS = 8
#: Blur (photo pixels) and relative change of the simulated view at which a pixel's weight
#: halves (see :func:`_photo_samples`).
EDGE_BLUR_PX = 1.5
EDGE_CHANGE = 0.01
#: Tile side (photo pixels) of the block bootstrap, and its replicates.
TILE_PX = 64
BOOTSTRAP = 40


@dataclass(frozen=True)
class StackPhoto:
    """One registered photo of the lit stack.

    Attributes
    ----------
    name
        What the messages call it (its file name).
    linear
        ``(H, W, C)`` linear photo (:func:`calibration.photo.decode`), before undistortion.
    saturated
        ``(H, W)`` bool: pixels at the top code value in any channel (clipped).
    pose
        The camera pose the alignment check estimated.
    comparison
        Its :func:`calibration.compare.compare_with_simulation` (registration and region).
    """

    name: str
    linear: np.ndarray = field(repr=False)
    saturated: np.ndarray = field(repr=False)
    pose: Pose
    comparison: Comparison


@dataclass(frozen=True)
class ChannelResponse:
    """The measured response of one channel: ``printed = f(requested)`` at the knots."""

    channel: str
    knots: tuple[float, ...]
    printed: tuple[float, ...]
    sigma: tuple[float, ...]
    requested_range: tuple[float, float]
    slope: float
    pixels: int
    rms_before: float
    rms_after: float

    def printed_for(self, requested: np.ndarray) -> np.ndarray:
        """``f(requested)``: interpolated in log–log between the knots, beyond them the power
        law fitted to all knots (:attr:`slope`), never above 1."""
        t = np.clip(np.asarray(requested, np.float64), 1e-9, None)
        lk = np.log(np.asarray(self.knots))
        lf = np.log(np.asarray(self.printed))
        lt = np.log(t)
        out = np.interp(lt, lk, lf)
        below, above = lt < lk[0], lt > lk[-1]
        out[below] = lf[0] + self.slope * (lt[below] - lk[0])
        out[above] = lf[-1] + self.slope * (lt[above] - lk[-1])
        return np.minimum(np.exp(out), 1.0)

    def summary(self) -> dict[str, object]:
        """JSON-ready numbers."""
        return {
            "channel": self.channel, "pixels": self.pixels,
            "requested_range": [round(v, 5) for v in self.requested_range],
            "log_log_slope": round(self.slope, 4),
            "knots": [round(v, 5) for v in self.knots],
            "printed": [round(v, 5) for v in self.printed],
            "sigma": [round(v, 5) for v in self.sigma],
            "rms_before": round(self.rms_before, 5), "rms_after": round(self.rms_after, 5),
        }


@dataclass(frozen=True)
class ResponseFit:
    """Result of :func:`fit_response`: one :class:`ChannelResponse` per mask channel."""

    channels: tuple[ChannelResponse, ...]
    photos: tuple[str, ...]
    notes: tuple[str, ...] = ()

    def summary(self) -> dict[str, object]:
        """JSON-ready numbers."""
        return {"photos": list(self.photos),
                "channels": [c.summary() for c in self.channels], "notes": list(self.notes)}


def saturated_pixels(image: np.ndarray) -> np.ndarray:
    """``(H, W)`` bool: pixels of a uint8/uint16 photo at the top code value in any channel
    (float photos: at 1.0)."""
    a = np.asarray(image)
    top = 255 if a.dtype == np.uint8 else 65535 if a.dtype == np.uint16 else 1.0
    sat = a >= top
    return np.asarray(sat.any(axis=2) if sat.ndim == 3 else sat, bool)


@dataclass
class _Samples:
    """The used pixels of one photo: log photo, per-sheet requests, tile, channel values."""

    photo: np.ndarray  # (M, C) linear
    sheets: np.ndarray  # (M, S, C) requested per sheet
    basis: np.ndarray  # (M, 6)
    tile: np.ndarray  # (M,) tile id, unique over photos
    flat: np.ndarray  # (M,) weight: 1 where the simulated view is locally flat


def _photo_samples(shot: StackPhoto, camera: CameraModel, layout: StackLayout,
                   masks: np.ndarray, misalignments: Mapping[int, Misalignment] | None,
                   rng: np.random.Generator, tile_offset: int,
                   counts: dict[str, int]) -> _Samples:
    """Register the photo as the comparison did and render every sheet alone."""
    cmp_ = shot.comparison
    photo = undistort_photo(np.asarray(shot.linear, np.float32), camera)
    sat = undistort_photo(shot.saturated.astype(np.float32)[..., None], camera)[..., 0]
    w, h = camera.image_size
    warp = np.asarray(cmp_.homography, np.float64)
    flags = cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP
    reg = cv2.warpPerspective(photo, warp, (w, h), flags=flags,
                              borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    if reg.ndim == 2:
        reg = reg[..., None]
    sat_reg = cv2.warpPerspective(sat, warp, (w, h), flags=flags,
                                  borderMode=cv2.BORDER_CONSTANT, borderValue=0) > 0
    sat_reg = cv2.dilate(sat_reg.astype(np.uint8), np.ones((5, 5), np.uint8)) > 0
    chans = masks.shape[3]
    if reg.shape[2] != chans:
        if reg.shape[2] == 3 and chans == 1:
            reg = reg.mean(axis=2, keepdims=True)
        else:
            raise CalibrationError(
                f"{shot.name}: a grey photo of a colour stack cannot give each channel's "
                "response; photograph it in colour")
    region = cmp_.region
    n_region = int(region.sum())
    n_sat = int((region & sat_reg).sum())
    counts["region"] += n_region
    counts["saturated"] += n_sat
    if n_region and n_sat / n_region > MAX_SATURATED:
        raise CalibrationError(
            f"{shot.name}: {n_sat / n_region:.0%} of the display is clipped at the top code "
            "value (over-exposed); lower the exposure so the brightest part of the display "
            "stays below full scale, and photograph it again")
    bright = float(np.percentile(reg[region & ~sat_reg], 99)) if n_region > n_sat else 0.0
    ok = region & ~sat_reg & np.all(reg > DARK_FLOOR * max(bright, 1e-6), axis=2)
    # where the simulated view changes fast (the squares of printed pixels, mask edges) the
    # camera's blur and the registration move light between pixels; such pixels are kept but
    # weighted down by how much a blur of EDGE_BLUR_PX changes the simulated view there
    sim = np.asarray(cmp_.simulated, np.float32).mean(axis=2)
    change = np.abs(cv2.GaussianBlur(sim, (0, 0), EDGE_BLUR_PX) - sim) / np.maximum(sim, 1e-3)
    counts["dark"] += int((region & ~sat_reg).sum() - ok.sum())
    ys, xs = np.nonzero(ok)
    if ys.size > MAX_PIXELS_PER_PHOTO:
        pick = np.sort(rng.choice(ys.size, MAX_PIXELS_PER_PHOTO, replace=False))
        ys, xs = ys[pick], xs[pick]
    ppm = texture_resolution(camera, shot.pose, 2, tuple(layout.mask_centre_mm))
    planes = stack_textures(layout, masks, ppm, dict(misalignments or {}))
    sheets = np.empty((ys.size, len(planes), chans), np.float64)
    for k, plane in enumerate(planes):
        alone = render_view(camera, shot.pose, [plane], supersample=2, channels=chans,
                            refraction=layout.refraction)
        sheets[:, k] = alone[ys, xs]
    tiles_x = -(-w // TILE_PX)
    tile = tile_offset + (ys // TILE_PX) * tiles_x + xs // TILE_PX
    flat = 1.0 / (1.0 + (change[ys, xs].astype(np.float64) / EDGE_CHANGE) ** 2)
    return _Samples(reg[ys, xs].astype(np.float64), sheets,
                    gain_basis(h, w, ys.astype(np.float64), xs.astype(np.float64)), tile,
                    flat)


def _hat_features(log_t: np.ndarray, knots: np.ndarray) -> np.ndarray:
    """``(M, K)``: Σ over sheets of the linear-interpolation weights of each knot."""
    lt = np.clip(log_t, knots[0], knots[-1])
    idx = np.clip(np.searchsorted(knots, lt, side="right") - 1, 0, len(knots) - 2)
    a = (lt - knots[idx]) / (knots[idx + 1] - knots[idx])
    out = np.zeros((log_t.shape[0], len(knots)))
    rows = np.repeat(np.arange(log_t.shape[0])[:, None], log_t.shape[1], axis=1)
    np.add.at(out, (rows, idx), 1.0 - a)
    np.add.at(out, (rows, idx + 1), a)
    return out


def _solve_normal(ata: np.ndarray, atb: np.ndarray, n_gain: int) -> np.ndarray:
    """Bounded least squares from its normal equations (Cholesky factor as the matrix)."""
    scale = np.sqrt(np.maximum(np.diag(ata), 1e-300))
    m = ata / np.outer(scale, scale) + 1e-12 * np.eye(len(scale))
    r = np.linalg.cholesky(m).T
    z = np.linalg.solve(r.T, atb / scale)
    lo = np.r_[np.full(n_gain, -np.inf), np.zeros(len(scale) - n_gain)]
    sol = lsq_linear(r, z, bounds=(lo, np.full(len(scale), np.inf)), method="bvls")
    return np.asarray(sol.x) / scale


def _solve(a: np.ndarray, y: np.ndarray, w: np.ndarray, n_gain: int) -> np.ndarray:
    """Bounded weighted least squares (the curve's steps ≥ 0, the gains free)."""
    aw = a * w[:, None]
    return _solve_normal(aw.T @ a, aw.T @ y, n_gain)


def _robust_fit(a: np.ndarray, y: np.ndarray, base: np.ndarray, n_gain: int
                ) -> tuple[np.ndarray, np.ndarray]:
    """IRLS: Huber (3 rounds) then Tukey's biweight (3 rounds); returns x and final weights."""
    w = base.copy()
    x = _solve(a, y, w, n_gain)
    for it in range(6):
        r = (y - a @ x) * np.sqrt(base)
        s = max(1.4826 * float(np.median(np.abs(r))), 1e-9)
        u = np.abs(r) / s
        if it < 3:
            rw = np.where(u <= 1.345, 1.0, 1.345 / np.maximum(u, 1e-12))
        else:
            rw = np.where(u < 4.685, (1 - (u / 4.685) ** 2) ** 2, 0.0)
        w = base * rw
        x = _solve(a, y, w, n_gain)
    return x, w


def fit_response(shots: Sequence[StackPhoto], camera: CameraModel, layout: StackLayout,
                 masks: np.ndarray, misalignments: Mapping[int, Misalignment] | None = None,
                 *, channel_names: Sequence[str] | None = None, seed: int = 0) -> ResponseFit:
    """Fit the printer response common to every sheet from registered photos of the stack.

    Parameters
    ----------
    shots
        The photos with their poses and comparisons (:class:`StackPhoto`).
    camera, layout, masks, misalignments
        As for :func:`calibration.compare.compare_with_simulation`: the masks are the
        requested layer transmittances ``(N, H, W, C)``.
    channel_names
        Names of the mask channels (default ``gray`` or ``red, green, blue``).
    seed
        Seeds the pixel subset and the bootstrap (the fit is deterministic).

    Raises
    ------
    CalibrationError
        When the photos cannot support a fit: too few usable pixels, over-exposed, a grey
        photo of a colour stack, or no dynamic range in the requested transmittances.
    """
    if not shots:
        raise CalibrationError("no registered photo to measure the printer response from")
    chans = masks.shape[3]
    names = list(channel_names or (["gray"] if chans == 1 else list(RGB)))
    rng = np.random.default_rng(seed)
    counts = {"region": 0, "saturated": 0, "dark": 0}
    samples = []
    offset = 0
    w, h = camera.image_size
    n_tiles = (-(-w // TILE_PX)) * (-(-h // TILE_PX))
    for shot in shots:
        samples.append(_photo_samples(shot, camera, layout, masks, misalignments, rng, offset,
                                      counts))
        offset += n_tiles
    used = sum(s.photo.shape[0] for s in samples)
    if used < MIN_PIXELS:
        raise CalibrationError(
            f"only {used} usable display pixels in {len(shots)} photo(s) (need {MIN_PIXELS}): "
            f"{counts['region']} display pixels, {counts['saturated']} clipped, "
            f"{counts['dark']} too dark; photograph the display larger in the frame, "
            "exposed so its bright parts stay below full scale")
    notes: list[str] = []
    n_gain = 6 * len(samples)
    tiles = np.concatenate([s.tile for s in samples])
    flat = np.concatenate([s.flat for s in samples])
    gain = np.zeros((used, n_gain))  # each photo's gain basis in its own columns: every channel's
    row = 0
    for k, s in enumerate(samples):
        m = s.photo.shape[0]
        gain[row:row + m, 6 * k:6 * k + 6] = s.basis
        row += m
    out = []
    for c, name in enumerate(names):
        t = np.concatenate([s.sheets[:, :, c] for s in samples])
        p = np.concatenate([s.photo[:, c] for s in samples])
        lt = np.log(np.clip(t, 1e-6, 1.0))
        lo5, hi95 = np.percentile(lt, [5, 95])
        if hi95 - lo5 < math.log(MIN_RANGE):
            raise CalibrationError(
                f"channel {name}: the requested transmittances seen in the photos span only "
                f"{math.exp(lo5):.3f}–{math.exp(hi95):.3f} (5th–95th percentile); a response "
                "cannot be fitted without dynamic range (use a stack with contrast)")
        t_lo = float(np.exp(np.percentile(lt, 1)))
        knots = np.linspace(math.log(t_lo), 0.0, KNOTS)
        feat = _hat_features(lt, knots)  # (M, K)
        # log f at knot k = -Σ_{j ≥ k} d_j (j < K - 1), log f(1) = 0: d ≥ 0 keeps f monotone
        cum = -np.cumsum(feat[:, :-1], axis=1)
        a = np.concatenate([gain, cum], axis=1)
        y = np.log(p)
        base = p * p * flat  # value²: the weighted log residual is the linear one
        x, wts = _robust_fit(a, y, base, n_gain)
        logf = _knot_log_f(x[n_gain:])
        # before: the profile as believed (f = 1), gain alone
        believed = lt.sum(axis=1)  # log of the requests' product: f = 1
        x0, _ = _robust_fit(gain, y - believed, base, n_gain)
        fitted = gain @ x0
        gain_before = np.exp(fitted)
        model_before = np.exp(fitted + believed)
        model_after = np.exp(a @ x)
        keep = wts > 0
        rms_b = _rel_rms(p[keep], model_before[keep], gain_before[keep])
        rms_a = _rel_rms(p[keep], model_after[keep], np.exp(gain @ x[:n_gain])[keep])
        sigma = _bootstrap(a, y, wts, n_gain, tiles, rng)
        slope = float(np.polyfit(knots, logf, 1)[0])
        resp = ChannelResponse(name, tuple(float(v) for v in np.exp(knots)),
                               tuple(float(v) for v in np.exp(logf)),
                               tuple(float(v) for v in sigma),
                               (t_lo, 1.0), slope, int(keep.sum()), rms_b, rms_a)
        out.append(resp)
        dropped = 1.0 - float(keep.mean())
        if dropped > 0.2:
            notes.append(f"channel {name}: {dropped:.0%} of the pixels were left out as "
                         "outliers (occlusion, reflections, misregistration?)")
    if counts["saturated"]:
        notes.append(f"{counts['saturated']} clipped display pixels left out")
    return ResponseFit(tuple(out), tuple(s.name for s in shots), tuple(notes))


def _knot_log_f(d: np.ndarray) -> np.ndarray:
    """log f at every knot from the non-negative steps (the last knot is log f(1) = 0)."""
    return np.r_[-np.cumsum(d[::-1])[::-1], 0.0]


def _rel_rms(photo: np.ndarray, model: np.ndarray, gain: np.ndarray) -> float:
    """RMS of ``photo / gain − model / gain`` (backlight units, the camera's gain removed)."""
    return float(np.sqrt(np.mean(((photo - model) / gain) ** 2)))


def _bootstrap(a: np.ndarray, y: np.ndarray, w: np.ndarray, n_gain: int, tiles: np.ndarray,
               rng: np.random.Generator) -> np.ndarray:
    """Standard deviation of f at every knot over tile-resampled refits (each tile's normal
    equations summed once, then re-weighted per replicate)."""
    order = np.argsort(tiles, kind="stable")
    ids, starts = np.unique(tiles[order], return_index=True)
    bounds = np.r_[starts, order.size]
    k = a.shape[1]
    ata = np.empty((ids.size, k, k))
    atb = np.empty((ids.size, k))
    for i in range(ids.size):
        rows = order[bounds[i]:bounds[i + 1]]
        aw = a[rows] * w[rows, None]
        ata[i] = aw.T @ a[rows]
        atb[i] = aw.T @ y[rows]
    reps = []
    for _ in range(BOOTSTRAP):
        mult = np.bincount(rng.integers(0, ids.size, ids.size), minlength=ids.size)
        m = np.tensordot(mult, ata, axes=1)
        if np.any(np.diag(m)[:n_gain] <= 0):  # a photo drew no tile: skip the replicate
            continue
        reps.append(np.exp(_knot_log_f(_solve_normal(m, mult @ atb, n_gain)[n_gain:])))
    return np.std(np.asarray(reps), axis=0, ddof=1)


def updated_profile(old: PrinterProfile, fit: ResponseFit, *, source: str,
                    when: str | None = None) -> PrinterProfile:
    """The printer profile with the measured response folded into its tone curves.

    Asked for ``t`` the old profile printed value ``v = T_old⁻¹(t)`` and the stack shows
    ``f(t)``: the printer's real curve is ``T_new(v) = f(T_old(v))``. Every field but the tone
    curves, ``min_transmission`` (the new curves' darkest), ``calibrated``, ``created`` and the
    description (which records where the update came from) is kept.

    Raises
    ------
    CalibrationError
        When the fit's channels do not fit the profile (a colour fit needs red, green, blue).
    """
    by_name = {c.channel: c for c in fit.channels}
    curves = dict(old.tone_curves)
    if set(by_name) == {"gray"}:
        targets = {"gray": by_name["gray"]}
    elif set(by_name) == set(RGB):
        targets = {c: by_name[c] for c in RGB}
    else:
        raise CalibrationError(f"a response for channels {sorted(by_name)}: need gray or "
                               "red, green and blue")
    for name, resp in targets.items():
        base = old.tone_curves.get(name, old.tone_curves["gray"])
        v = np.asarray(base.value)
        t = resp.printed_for(np.asarray(base.transmittance))
        t = t / t[-1] if t[-1] > 0 else t
        keep_v, keep_t = [float(v[0])], [float(t[0])]
        for vi, ti in zip(v[1:], t[1:], strict=True):
            if ti > keep_t[-1] * (1 + 1e-6):
                keep_v.append(float(vi))
                keep_t.append(float(ti))
            elif vi == v[-1]:  # keep the white end at value 1
                keep_v[-1], keep_t[-1] = float(vi), float(ti)
        curves[name] = ToneCurve(tuple(keep_v), tuple(keep_t))
    if "gray" not in targets:  # colour update: the gray curve as the channels' mean response
        g = old.tone_curves["gray"]
        t = np.mean([by_name[c].printed_for(np.asarray(g.transmittance)) for c in RGB], axis=0)
        pts = [(float(v), float(x)) for v, x in zip(g.value, t / t[-1], strict=True)]
        pv, pt = [pts[0][0]], [pts[0][1]]
        for v_, t_ in pts[1:]:
            if t_ > pt[-1] * (1 + 1e-6):
                pv.append(v_)
                pt.append(t_)
        curves["gray"] = ToneCurve(tuple(pv), tuple(pt))
    min_t = max(c.darkest for c in curves.values())
    photos = ", ".join(fit.photos[:3]) + (" …" if len(fit.photos) > 3 else "")
    slopes = ", ".join(f"{c.channel} {c.slope:.3f}" for c in fit.channels)
    stamp = when or _dt.datetime.now().replace(microsecond=0).isoformat()
    note = (f" Tone curves updated {stamp} from photos of the assembled stack {source} "
            f"({photos}): measured printed/requested response (log-log slope {slopes}) "
            f"applied to the curves of {old.name} ({old.source}).")
    return replace(old, tone_curves=curves, min_transmission=float(min_t), calibrated=True,
                   created=stamp, description=(old.description + note).strip(),
                   source="<updated>")
