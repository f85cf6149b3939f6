"""The report's two data plots drawn with Pillow: PSNR against run time, PSNR per view.

matplotlib takes about half a second to import and a tenth of a second per figure: more
than a small ``optimize`` run needs for everything else (issue 17: a small job must feel
instant). These two plots are simple enough to draw directly: axes, ticks at round values,
grid, a line with markers, a heat map with its colour bar, text in matplotlib's own font
(DejaVu Sans, which matplotlib ships; Pillow's default font where matplotlib is missing).
Everything is drawn at twice the size and reduced by area averaging, which smooths lines and
text as matplotlib's renderer does. The sizes are matplotlib's former figures' (110 dpi), so
the report shows them at the same size.
"""

from __future__ import annotations

import functools
import importlib.util
import itertools
import math
import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw, ImageFont

from layered3d import colormaps
from optimize.atomic import atomic_path

#: Supersampling factor: drawn at this multiple of the size, then reduced.
SCALE = 2
#: Colours (matplotlib's ``tab:blue``, ``tab:red``; axes, grid, text).
BLUE, RED, BLACK, GRID, WHITE = (31, 119, 180), (214, 39, 40), (0, 0, 0), (224, 224, 224), (255, 255, 255)
#: Font sizes in pixels of the final image (matplotlib's 10 pt and 12 pt at 110 dpi).
TEXT_PX, TITLE_PX, SMALL_PX = 15, 18, 12

Box = tuple[float, float, float, float]


@functools.cache
def _font_file() -> str | None:
    """matplotlib's DejaVu Sans (found without importing matplotlib), or ``None``."""
    spec = importlib.util.find_spec("matplotlib")
    for folder in (spec.submodule_search_locations or []) if spec else []:
        path = Path(folder) / "mpl-data" / "fonts" / "ttf" / "DejaVuSans.ttf"
        if path.is_file():
            return str(path)
    return None


@functools.cache
def font(px: int) -> ImageFont.FreeTypeFont | ImageFont.ImageFont:
    """The plots' font at ``px`` pixels (of the supersampled drawing)."""
    path = _font_file()
    if path is not None:
        return ImageFont.truetype(path, px)
    return ImageFont.load_default(px)


def nice_ticks(lo: float, hi: float, most: int = 9) -> list[float]:
    """Round tick values within ``[lo, hi]``: steps of 1, 2, 2.5 or 5 × 10^k, at most
    ``most`` ticks (as matplotlib's default locator chooses them)."""
    if not (math.isfinite(lo) and math.isfinite(hi)) or hi <= lo:
        return [lo] if math.isfinite(lo) else []
    span = hi - lo
    base = 10.0 ** math.floor(math.log10(span / most))
    for m in (1, 2, 2.5, 5, 10, 20, 25, 50, 100):
        step = m * base
        first = math.ceil(lo / step - 1e-9)
        last = math.floor(hi / step + 1e-9)
        if last - first + 1 <= most:
            return [k * step for k in range(first, last + 1)]
    return [lo, hi]


def tick_text(values: Sequence[float]) -> list[str]:
    """Tick labels with the decimals the ticks' spacing needs (``0.5`` → one decimal)."""
    vals = list(values)
    if len(vals) < 2:
        return [f"{v:g}" for v in vals]
    step = min(abs(b - a) for a, b in itertools.pairwise(vals))
    decimals = 0
    while decimals < 6 and abs(step * 10**decimals - round(step * 10**decimals)) > 1e-6:
        decimals += 1
    return [f"{v:.{decimals}f}".replace("-", "\u2212") if v < 0 else f"{v:.{decimals}f}"
            for v in vals]


def _padded(lo: float, hi: float, margin: float = 0.05) -> tuple[float, float]:
    """A data range widened by ``margin`` of its span each side (a point: ±0.5 or ±5 %)."""
    if hi <= lo:
        pad = 0.5 if lo == 0 else abs(lo) * 0.05
        return lo - pad, hi + pad
    pad = (hi - lo) * margin
    return lo - pad, hi + pad


class Canvas:
    """A white image drawn at :data:`SCALE` × its size, in final-image pixel coordinates."""

    def __init__(self, width: int, height: int) -> None:
        self.size = (width, height)
        self.image = Image.new("RGB", (width * SCALE, height * SCALE), WHITE)
        self.draw = ImageDraw.Draw(self.image)

    @staticmethod
    def _s(v: float) -> float:
        return v * SCALE

    def line(self, points: Sequence[tuple[float, float]], colour: tuple[int, int, int],
             width: float = 1.0) -> None:
        """A polyline through ``points``."""
        self.draw.line([(self._s(x), self._s(y)) for x, y in points], fill=colour,
                       width=max(1, round(width * SCALE)), joint="curve")

    def rect(self, box: Box, outline: tuple[int, int, int] | None = None,
             fill: tuple[int, int, int] | None = None, width: float = 1.0) -> None:
        """A rectangle ``(x0, y0, x1, y1)``."""
        self.draw.rectangle([self._s(v) for v in box], outline=outline, fill=fill,
                            width=max(1, round(width * SCALE)))

    def dot(self, x: float, y: float, radius: float, colour: tuple[int, int, int]) -> None:
        """A filled circle."""
        r = self._s(radius)
        self.draw.ellipse([self._s(x) - r, self._s(y) - r, self._s(x) + r, self._s(y) + r],
                          fill=colour)

    def star(self, x: float, y: float, radius: float, colour: tuple[int, int, int]) -> None:
        """A filled five-pointed star."""
        pts = []
        for k in range(10):
            r = radius if k % 2 == 0 else radius * 0.4
            a = math.pi / 2 + k * math.pi / 5
            pts.append((self._s(x + r * math.cos(a)), self._s(y - r * math.sin(a))))
        self.draw.polygon(pts, fill=colour)

    def text(self, x: float, y: float, text: str, anchor: str = "mm", px: int = TEXT_PX,
             colour: tuple[int, int, int] = BLACK, vertical: bool = False) -> None:
        """``text`` at ``(x, y)`` with Pillow's ``anchor`` (``"mm"``: centred); ``vertical``
        reads bottom to top, centred at the point."""
        f = font(px * SCALE)
        if not vertical:
            self.draw.text((self._s(x), self._s(y)), text, fill=colour, font=f, anchor=anchor)
            return
        left, top, right, bottom = self.draw.textbbox((0, 0), text, font=f, anchor="lt")
        label = Image.new("RGB", (int(right - left) + 2, int(bottom - top) + 2), WHITE)
        ImageDraw.Draw(label).text((1 - left, 1 - top), text, fill=colour, font=f, anchor="lt")
        label = label.rotate(90, expand=True)
        self.image.paste(label, (round(self._s(x) - label.width / 2),
                                 round(self._s(y) - label.height / 2)))

    def text_width(self, text: str, px: int = TEXT_PX) -> float:
        """Width of ``text`` in final-image pixels."""
        left, _top, right, _bottom = self.draw.textbbox((0, 0), text, font=font(px * SCALE))
        return (right - left) / SCALE

    def paste(self, pixels: np.ndarray, box: Box) -> None:
        """An RGB array stretched (nearest) over ``box``."""
        x0, y0, x1, y1 = (round(self._s(v)) for v in box)
        img = Image.fromarray(np.ascontiguousarray(pixels)).resize((x1 - x0, y1 - y0),
                                                                   Image.Resampling.NEAREST)
        self.image.paste(img, (x0, y0))

    def save(self, path: str | os.PathLike) -> None:
        """Reduce to the final size (area averaging) and write the PNG atomically."""
        small = self.image.resize(self.size, Image.Resampling.BOX)
        with atomic_path(path) as tmp:
            small.save(tmp, format="PNG", compress_level=1)


class Axis:
    """A linear map from data values ``lo..hi`` to pixels ``p0..p1``."""

    def __init__(self, lo: float, hi: float, p0: float, p1: float) -> None:
        self.lo, self.hi, self.p0, self.p1 = lo, hi, p0, p1

    def __call__(self, v: float) -> float:
        return self.p0 + (v - self.lo) / (self.hi - self.lo) * (self.p1 - self.p0)


def _frame_with_ticks(c: Canvas, box: Box, xs: Axis, ys: Axis, xticks: list[float],
                      yticks: list[float], grid: bool) -> None:
    """The axes' frame, ticks and tick labels (below and left), with a grid if asked."""
    x0, y0, x1, y1 = box
    for v, label in zip(xticks, tick_text(xticks)):
        px = xs(v)
        if grid:
            c.line([(px, y0), (px, y1)], GRID)
        c.line([(px, y1), (px, y1 + 4)], BLACK)
        c.text(px, y1 + 7, label, "mt")
    for v, label in zip(yticks, tick_text(yticks)):
        py = ys(v)
        if grid:
            c.line([(x0, py), (x1, py)], GRID)
        c.line([(x0 - 4, py), (x0, py)], BLACK)
        c.text(x0 - 7, py, label, "rm")
    c.rect(box, outline=BLACK)


def plot_history(path: str | os.PathLike, seconds: Sequence[float], psnr_db: Sequence[float],
                 iteration_ticks: tuple[list[float], list[str]],
                 as_printed_db: float | None = None) -> None:
    """``psnr_time.png``: the solver model's PSNR against wall time (dots joined), the
    iterations marked on a top axis at the times they ended (``iteration_ticks``: positions
    in seconds and labels), and the as-printed PSNR as a red star at the end."""
    c = Canvas(660, 396)
    box = (70.0, 64.0, 640.0, 334.0)
    finite = [(s, p) for s, p in zip(seconds, psnr_db) if math.isfinite(s) and math.isfinite(p)]
    ys_all = [p for _s, p in finite] + ([as_printed_db] if as_printed_db is not None
                                        and math.isfinite(as_printed_db) else [])
    xlo, xhi = _padded(min((s for s, _p in finite), default=0.0),
                       max((s for s, _p in finite), default=1.0))
    ylo, yhi = _padded(min(ys_all, default=0.0), max(ys_all, default=1.0))
    xs, ys = Axis(xlo, xhi, box[0], box[2]), Axis(ylo, yhi, box[3], box[1])
    _frame_with_ticks(c, box, xs, ys, nice_ticks(xlo, xhi), nice_ticks(ylo, yhi, 8), True)
    points = [(xs(s), ys(p)) for s, p in finite]
    if len(points) > 1:
        c.line(points, BLUE, 1.4)
    for x, y in points:
        c.dot(x, y, 2.5, BLUE)
    legend = [("solver model", "line")]
    if as_printed_db is not None and math.isfinite(as_printed_db) and finite:
        c.star(xs(finite[-1][0]), ys(as_printed_db), 9.0, RED)
        legend.append((f"as printed: {as_printed_db:.2f} dB", "star"))
    if len(legend) > 1:  # lower right, as matplotlib's legend(loc="lower right")
        width = max(c.text_width(t, SMALL_PX) for t, _k in legend) + 44
        lx1, ly1 = box[2] - 8, box[3] - 8
        lx0, ly0 = lx1 - width, ly1 - 22 * len(legend) - 6
        c.rect((lx0, ly0, lx1, ly1), outline=(204, 204, 204), fill=WHITE)
        for k, (label, kind) in enumerate(legend):
            y = ly0 + 14 + 22 * k
            if kind == "line":
                c.line([(lx0 + 8, y), (lx0 + 32, y)], BLUE, 1.4)
                c.dot(lx0 + 20, y, 2.5, BLUE)
            else:
                c.star(lx0 + 20, y, 8.0, RED)
            c.text(lx0 + 40, y, label, "lm", SMALL_PX)
    positions, labels = iteration_ticks
    for pos, label in zip(positions, labels):
        if math.isfinite(pos) and xlo <= pos <= xhi:
            c.line([(xs(pos), box[1] - 4), (xs(pos), box[1])], BLACK)
            c.text(xs(pos), box[1] - 7, label, "mb")
    c.text(355, 8, "Error against run time", "mt", TITLE_PX)
    c.text(355, 30, "iteration (at the time it ended)", "mt")
    c.text((box[0] + box[2]) / 2, 386, "wall time (s)", "mb")
    c.text(14, (box[1] + box[3]) / 2, "PSNR (dB) vs input", vertical=True)
    c.save(path)


def plot_view_psnr(path: str | os.PathLike, per_view: Sequence[Sequence[float]],
                   title: str = "PSNR per view as printed (dB)") -> None:
    """``psnr_views.png``: the PSNR of every view as printed (dB) as a heat map (*viridis*;
    rows are view rows ``i`` from the top, columns view columns ``j``) with its colour bar;
    ``title`` names another per-view quantity in dB (``simulate --poses``: the loss)."""
    a = np.asarray(per_view, dtype=np.float64)
    if a.ndim != 2 or a.size == 0:
        raise ValueError(f"per-view PSNR must be a non-empty (U, V) table, got shape {a.shape}")
    c = Canvas(462, 396)
    rows, cols = a.shape
    finite = a[np.isfinite(a)]
    vlo, vhi = (float(finite.min()), float(finite.max())) if finite.size else (0.0, 1.0)
    if vhi <= vlo:
        vlo, vhi = vlo - 0.5, vhi + 0.5
    # the map keeps square cells inside the area left of the colour bar
    area = (64.0, 36.0, 360.0, 340.0)
    cell = min((area[2] - area[0]) / cols, (area[3] - area[1]) / rows)
    w, h = cell * cols, cell * rows
    x0 = area[0] + ((area[2] - area[0]) - w) / 2
    y0 = area[1] + ((area[3] - area[1]) - h) / 2
    box = (x0, y0, x0 + w, y0 + h)
    norm = np.clip((np.where(np.isfinite(a), a, vhi) - vlo) / (vhi - vlo), 0.0, 1.0)
    c.paste(colormaps.apply("viridis", norm), box)
    xs, ys = Axis(-0.5, cols - 0.5, box[0], box[2]), Axis(-0.5, rows - 0.5, box[1], box[3])
    xt = [v for v in nice_ticks(0, cols - 1, 8) if float(v).is_integer()] or [0.0]
    yt = [v for v in nice_ticks(0, rows - 1, 8) if float(v).is_integer()] or [0.0]
    _frame_with_ticks(c, box, xs, ys, xt, yt, False)
    # the colour bar, as tall as the map
    bar = (box[2] + 24, box[1], box[2] + 42, box[3])
    ramp = colormaps.apply("viridis", np.linspace(1.0, 0.0, 256)[:, None])
    c.paste(ramp, bar)
    c.rect(bar, outline=BLACK)
    bs = Axis(vlo, vhi, bar[3], bar[1])
    ticks = nice_ticks(vlo, vhi, 7)
    for v, label in zip(ticks, tick_text(ticks)):
        c.line([(bar[2], bs(v)), (bar[2] + 4, bs(v))], BLACK)
        c.text(bar[2] + 7, bs(v), label, "lm")
    c.text((box[0] + box[2]) / 2, 8, title, "mt", TITLE_PX)
    c.text((box[0] + box[2]) / 2, min(386, box[3] + 44), "view column j", "mb")
    c.text(14, (box[1] + box[3]) / 2, "view row i", vertical=True)
    c.save(path)


def plot_colour_bar(path: str | os.PathLike, name: str, vmax: float, label: str) -> None:
    """A horizontal colour bar of the colour map ``name`` over ``0 … vmax`` with round
    ticks, ``label`` below, and a triangle at the right end: values above ``vmax`` take the
    last colour."""
    c = Canvas(462, 99)
    bar = (23.0, 20.0, 420.0, 44.0)
    ramp = colormaps.apply(name, np.linspace(0.0, 1.0, 512)[None, :])
    c.paste(ramp, bar)
    tip = (bar[2] + 19, (bar[1] + bar[3]) / 2)
    last = tuple(int(v) for v in colormaps.table(name)[colormaps.ENTRIES - 1])
    c.draw.polygon([(c._s(bar[2]), c._s(bar[1])), (c._s(tip[0]), c._s(tip[1])),
                    (c._s(bar[2]), c._s(bar[3]))], fill=last, outline=BLACK, width=SCALE)
    c.rect(bar, outline=BLACK)
    xs = Axis(0.0, vmax, bar[0], bar[2])
    ticks = nice_ticks(0.0, vmax, 7)
    for v, text in zip(ticks, tick_text(ticks)):
        c.line([(xs(v), bar[3]), (xs(v), bar[3] + 4)], BLACK)
        c.text(xs(v), bar[3] + 7, text, "mt")
    c.text((bar[0] + bar[2]) / 2, 94, label, "mb")
    c.save(path)
