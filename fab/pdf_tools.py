"""Drawing helpers shared by the mask PDF and the calibration target (reportlab + pikepdf).

Coordinates given to these helpers are mm from the *top-left* of the page, y down; they are
converted to PDF points (origin bottom-left) here. Images are embedded losslessly (Flate,
8 bit, exact pixels: ``rl_config.useA85`` off, PIL ``L``/``RGB`` through ``ImageReader``) and
:func:`finish_pdf` marks every image ``/Interpolate false`` (reportlab writes no such key).
"""

from __future__ import annotations

import contextlib
import io
import os
from collections.abc import Callable, Iterator, Sequence

import numpy as np
import pikepdf
from PIL import Image
from reportlab import rl_config
from reportlab.lib.utils import ImageReader
from reportlab.pdfgen.canvas import Canvas

from optimize.atomic import atomic_path

MM = 72.0 / 25.4  # points per mm


@contextlib.contextmanager
def lossless_images() -> Iterator[None]:
    """Turn off reportlab's ASCII85 image encoding for the block (restored afterwards)."""
    old = rl_config.useA85
    rl_config.useA85 = 0
    try:
        yield
    finally:
        rl_config.useA85 = old


class PageCanvas:
    """A reportlab canvas addressed in mm from the page's top-left corner."""

    def __init__(self, width_mm: float, height_mm: float, title: str = "") -> None:
        self.buffer = io.BytesIO()
        self.width_mm, self.height_mm = width_mm, height_mm
        self.c = Canvas(
            self.buffer, pagesize=(width_mm * MM, height_mm * MM), invariant=1, pageCompression=1
        )
        self.c.setTitle(title)
        self.c.setCreator("layered3d fab")
        self.c.setProducer("layered3d fab (reportlab + pikepdf)")

    def new_page(self) -> None:
        """End the current page."""
        self.c.showPage()

    def pt(self, x_mm: float, y_mm: float) -> tuple[float, float]:
        """Page mm (top-left origin, y down) → PDF points (bottom-left origin, y up)."""
        return x_mm * MM, (self.height_mm - y_mm) * MM

    def rects(self, rects: Sequence[tuple[float, float, float, float]], grey: float = 0.0) -> None:
        """Fill rectangles ``(x, y, w, h)`` (mm, y down) as one path (no seams between them)."""
        if not rects:
            return
        self.c.setFillGray(grey)
        p = self.c.beginPath()
        for x, y, w, h in rects:
            px, py = self.pt(x, y + h)
            p.rect(px, py, w * MM, h * MM)
        self.c.drawPath(p, fill=1, stroke=0)

    def line(self, x0: float, y0: float, x1: float, y1: float, width_mm: float = 0.1) -> None:
        """A black line (mm)."""
        self.c.setStrokeGray(0.0)
        self.c.setLineWidth(width_mm * MM)
        self.c.line(*self.pt(x0, y0), *self.pt(x1, y1))

    def cross(self, x: float, y: float, arm_mm: float, width_mm: float = 0.1) -> None:
        """A vector cross centred at ``(x, y)``, plus a small circle for the eye."""
        self.line(x - arm_mm, y, x + arm_mm, y, width_mm)
        self.line(x, y - arm_mm, x, y + arm_mm, width_mm)
        self.c.setLineWidth(width_mm * MM)
        self.c.circle(*self.pt(x, y), arm_mm * 0.4 * MM, stroke=1, fill=0)

    def text(
        self, x: float, y: float, s: str, size_pt: float = 7.0, align: str = "left",
        bold: bool = False,
    ) -> None:
        """Black text with its baseline at ``y`` mm."""
        self.c.setFillGray(0.0)
        self.c.setFont("Helvetica-Bold" if bold else "Helvetica", size_pt)
        px, py = self.pt(x, y)
        {"left": self.c.drawString, "center": self.c.drawCentredString,
         "right": self.c.drawRightString}[align](px, py, s)

    def image(
        self, pixels: np.ndarray, x: float, y: float, w_mm: float, h_mm: float,
        mirror: bool = False,
    ) -> None:
        """Embed ``uint8`` pixels ``(H, W)`` or ``(H, W, 3)`` exactly, at ``w_mm`` × ``h_mm``.

        With ``mirror`` the image is drawn flipped left-right (same embedded pixels).
        """
        a = np.ascontiguousarray(pixels, dtype=np.uint8)
        if a.ndim == 3 and a.shape[2] == 1:
            a = a[..., 0]
        img = Image.fromarray(a, mode="L" if a.ndim == 2 else "RGB")
        px, py = self.pt(x, y + h_mm)
        with lossless_images():
            if mirror:
                self.c.saveState()
                self.c.translate(px + w_mm * MM, py)
                self.c.scale(-1, 1)
                self.c.drawImage(ImageReader(img), 0, 0, width=w_mm * MM, height=h_mm * MM)
                self.c.restoreState()
            else:
                self.c.drawImage(ImageReader(img), px, py, width=w_mm * MM, height=h_mm * MM)

    def scale_bar(self, x: float, y: float, length_mm: float = 50.0, tick_mm: float = 10.0) -> None:
        """A scale bar of ``length_mm`` starting at ``(x, y)`` (its top-left), ticks, label."""
        self.rects([(x, y, length_mm, 0.5)])
        n = round(length_mm / tick_mm)
        for i in range(n + 1):
            tx = x + i * tick_mm
            self.line(tx, y, tx, y + 2.0, 0.15)
        self.text(x + length_mm / 2, y + 4.5, f"{length_mm:g} mm", 6, "center")

    def ruler(self, x: float, y: float, length_mm: float = 100.0) -> None:
        """A ruler with 1 mm ticks (5 and 10 mm longer) and cm numbers; ``y`` is its top."""
        self.line(x, y, x + length_mm, y, 0.15)
        for i in range(round(length_mm) + 1):
            tick = 4.0 if i % 10 == 0 else (2.5 if i % 5 == 0 else 1.5)
            self.line(x + i, y, x + i, y + tick, 0.1)
            if i % 10 == 0:
                self.text(x + i, y + 7.0, str(i // 10 if i < length_mm else f"{i // 10} cm"), 5,
                          "center")

    def save_bytes(self) -> bytes:
        """Finish the document and return its bytes (before :func:`finish_pdf`)."""
        self.c.save()
        return self.buffer.getvalue()


def finish_pdf(
    raw: bytes,
    out_path: str | os.PathLike[str],
    before_replace: Callable[[], None] | None = None,
) -> None:
    """Mark every image ``/Interpolate false``, check it is Flate-only, write atomically.

    Parameters
    ----------
    raw
        The PDF from reportlab.
    out_path
        Final path; the file appears only complete (temporary file + ``os.replace``).
    before_replace
        Called after the PDF is written to the temporary file and before it is renamed
        (used to write a sidecar first, or to inject a failure in tests).
    """
    with pikepdf.open(io.BytesIO(raw)) as pdf:
        for page in pdf.pages:
            xobjects: pikepdf.Object | dict[str, pikepdf.Object] = page.Resources.get("/XObject", {})
            for _, xobj in xobjects.items():
                if xobj.get("/Subtype") != "/Image":
                    continue
                filters = xobj.get("/Filter")
                names = [str(f) for f in (filters if isinstance(filters, pikepdf.Array) else
                                          [filters])] if filters is not None else []
                if any(n not in ("/FlateDecode",) for n in names):
                    raise RuntimeError(f"image with a lossy or unexpected filter {names}")
                xobj.Interpolate = False
        with atomic_path(out_path) as tmp:
            with open(tmp, "wb") as fh:
                pdf.save(fh, deterministic_id=True)
            if before_replace is not None:
                before_replace()
