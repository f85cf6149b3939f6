"""Sheet sizes and packing of equal-sized blocks onto sheets (geometry only, mm, y down)."""

from __future__ import annotations

import math
import re
from dataclasses import dataclass

from fab.errors import LayoutError

#: Named sheet sizes, (width, height) in mm, portrait.
SHEETS_MM: dict[str, tuple[float, float]] = {
    "A3": (297.0, 420.0),
    "A4": (210.0, 297.0),
    "A5": (148.0, 210.0),
    "Letter": (215.9, 279.4),
    "Legal": (215.9, 355.6),
    "Tabloid": (279.4, 431.8),
}


@dataclass(frozen=True)
class Sheet:
    """A sheet: ``name`` and portrait ``width_mm`` × ``height_mm``."""

    name: str
    width_mm: float
    height_mm: float

    def landscape(self) -> Sheet:
        """The same sheet turned to landscape."""
        return Sheet(f"{self.name} landscape", self.height_mm, self.width_mm)


def parse_sheet(spec: str) -> Sheet:
    """Parse ``A4``, ``Letter`` (any case) or ``WxH`` in mm (``300x400``, ``210.5x297``).

    Raises
    ------
    LayoutError
        For an unknown name or a non-positive size.
    """
    text = spec.strip()
    for name, (w, h) in SHEETS_MM.items():
        if text.lower() == name.lower():
            return Sheet(name, w, h)
    m = re.fullmatch(r"(\d+(?:\.\d*)?)\s*[xX×]\s*(\d+(?:\.\d*)?)(?:\s*mm)?", text)
    if not m:
        raise LayoutError(
            f"--sheet {spec!r}: expected one of {', '.join(SHEETS_MM)} or WIDTHxHEIGHT in mm"
        )
    w, h = float(m.group(1)), float(m.group(2))
    if w <= 0 or h <= 0:
        raise LayoutError(f"--sheet {spec!r}: width and height must be > 0 mm")
    return Sheet(f"{w:g}x{h:g}mm", w, h)


@dataclass(frozen=True)
class Placement:
    """Where item ``item`` lands: page ``page``, block top-left ``(x_mm, y_mm)`` from the
    page's top-left corner."""

    item: int
    page: int
    x_mm: float
    y_mm: float


def pack(
    n_items: int,
    block_w_mm: float,
    block_h_mm: float,
    sheet: Sheet,
    *,
    margin_mm: float = 10.0,
    spacing_mm: float = 4.0,
    per_page: int | None = None,
    pitch_mm: float | None = None,
    what: str = "mask block",
) -> tuple[Sheet, list[Placement]]:
    """Place ``n_items`` equal blocks on as few sheets as possible, row by row.

    Parameters
    ----------
    per_page
        At most this many blocks per page (``1``: one per page); ``None``: as many as fit.
    pitch_mm
        When given, block positions snap to this grid (the printer pixel pitch).

    Returns
    -------
    (sheet, placements)
        The sheet in the orientation used (landscape when only that fits) and the placements.

    Raises
    ------
    LayoutError
        When a block does not fit the sheet inside its margins.
    """
    if margin_mm < 0 or spacing_mm < 0:
        raise LayoutError("margin and spacing must be >= 0 mm")

    def grid(sh: Sheet) -> tuple[int, int]:
        cols = math.floor((sh.width_mm - 2 * margin_mm + spacing_mm) / (block_w_mm + spacing_mm))
        rows = math.floor((sh.height_mm - 2 * margin_mm + spacing_mm) / (block_h_mm + spacing_mm))
        return max(cols, 0), max(rows, 0)

    cols, rows = grid(sheet)
    if cols * rows == 0:
        lcols, lrows = grid(sheet.landscape())
        if lcols * lrows == 0:
            need_w, need_h = sorted((block_w_mm + 2 * margin_mm, block_h_mm + 2 * margin_mm))
            raise LayoutError(
                f"{what} of {block_w_mm:.1f} x {block_h_mm:.1f} mm does not fit sheet "
                f"{sheet.name} ({sheet.width_mm:g} x {sheet.height_mm:g} mm) inside "
                f"{margin_mm:g} mm margins, in either orientation; it needs a sheet of at least "
                f"{math.ceil(need_w):g} x {math.ceil(need_h):g} mm (--sheet "
                f"{math.ceil(need_w):g}x{math.ceil(need_h):g}, or a larger standard size)"
            )
        sheet, cols, rows = sheet.landscape(), lcols, lrows
    cap = cols * rows if per_page is None else max(1, min(per_page, cols * rows))
    cols_used = min(cols, cap, n_items)
    rows_used = min(rows, math.ceil(min(cap, n_items) / cols_used))
    x0 = (sheet.width_mm - (cols_used * block_w_mm + (cols_used - 1) * spacing_mm)) / 2
    y0 = (sheet.height_mm - (rows_used * block_h_mm + (rows_used - 1) * spacing_mm)) / 2

    def snap(v: float) -> float:
        return v if pitch_mm is None else round(v / pitch_mm) * pitch_mm

    out = []
    for i in range(n_items):
        page, k = divmod(i, cap)
        r, c = divmod(k, cols_used)
        out.append(
            Placement(
                i,
                page,
                snap(x0 + c * (block_w_mm + spacing_mm)),
                snap(y0 + r * (block_h_mm + spacing_mm)),
            )
        )
    return sheet, out
