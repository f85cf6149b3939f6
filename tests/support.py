"""Helpers shared by the tests: small displays and geometries, required tools."""

from __future__ import annotations

import os
import shutil
from html.parser import HTMLParser

import pytest

from optimize.display import Display
from optimize.lightfield import ObliqueGeometry, PerspectiveGeometry

GEOMETRIES = {
    "perspective": PerspectiveGeometry(baseline_y_mm=30.0, baseline_x_mm=40.0, camera_distance_mm=250.0),
    "oblique": ObliqueGeometry(fov_y_deg=12.0, fov_x_deg=16.0),
}


def small_display(layers: int = 3, rows: int = 20, cols: int = 24, thickness: float = 8.0,
                  t_min: float = 0.05) -> Display:
    return Display(layers=layers, rows=rows, cols=cols, height_mm=30.0, width_mm=36.0,
                   thickness_mm=thickness, min_transmission=t_min)


def skip_or_fail_under_ci(message: str) -> None:
    """Skip the test for a missing tool or library, but fail under CI (``.ci/run`` installs
    them, so a missing one there is a broken CI set-up, not a skip)."""
    if os.environ.get("CI"):
        pytest.fail(message)
    pytest.skip(message)


def require_tool(name: str, hint: str) -> str:
    """Path of the executable ``name``; see :func:`skip_or_fail_under_ci` when it is missing."""
    exe = shutil.which(name)
    if exe is None:
        skip_or_fail_under_ci(f"{name} is not installed ({hint})")
        raise AssertionError("unreachable")  # pragma: no cover - skip/fail raise
    return exe


class _Tables(HTMLParser):
    def __init__(self) -> None:
        super().__init__()
        self.tables: dict[str, list[list[str]]] = {}
        self.texts: dict[str, list[str]] = {}
        self._table: list[list[str]] | None = None
        self._cell: list[str] | None = None
        self._p: tuple[str, list[str]] | None = None

    def handle_starttag(self, tag, attrs):
        cls = dict(attrs).get("class") or ""
        if tag == "table":
            self._table = self.tables.setdefault(cls, [])
        elif tag == "tr" and self._table is not None:
            self._table.append([])
        elif tag in ("td", "th") and self._table is not None:
            self._cell = []
        elif tag == "p":
            self._p = (cls, [])

    def handle_endtag(self, tag):
        if tag in ("td", "th") and self._cell is not None and self._table:
            self._table[-1].append("".join(self._cell).strip())
            self._cell = None
        elif tag == "table":
            self._table = None
        elif tag == "p" and self._p is not None:
            self.texts.setdefault(self._p[0], []).append("".join(self._p[1]).strip())
            self._p = None

    def handle_data(self, data):
        if self._cell is not None:
            self._cell.append(data)
        if self._p is not None:
            self._p[1].append(data)


def html_tables(page: str) -> tuple[dict[str, list[list[str]]], dict[str, list[str]]]:
    """The tables of an HTML page (by class: rows of cell texts, header rows included) and its
    paragraphs' texts (by class), parsed with the standard library's HTML parser."""
    parser = _Tables()
    parser.feed(page)
    parser.close()
    return parser.tables, parser.texts
