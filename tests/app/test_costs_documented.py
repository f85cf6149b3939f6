"""The measured costs the plan and the help use (optimize/costs.py) are the README's."""

from __future__ import annotations

import re
from pathlib import Path

from layered3d.cli import build_parser, command_parser
from optimize.costs import EXACT_COST

README = Path(__file__).resolve().parents[2] / "README.md"


def test_readme_cost_table_is_the_plans():
    text = README.read_text(encoding="utf-8")
    for kind, label in (("perspective", "perspective (core benchmark)"), ("oblique", "oblique")):
        row = re.search(rf"^\| {re.escape(label)} \|.*\| ([0-9.]+)× \|$", text, re.MULTILINE)
        assert row, f"README has no cost row for {label}"
        assert float(row.group(1)) == EXACT_COST[kind], (kind, row.group(0))


def test_help_states_the_plans_cost():
    parser = command_parser(build_parser(), "optimize")
    action = next(a for a in parser._actions if "--refraction" in a.option_strings)
    assert f"{EXACT_COST['perspective']:g}×" in action.help
    assert f"{EXACT_COST['oblique']:g}×" in action.help
