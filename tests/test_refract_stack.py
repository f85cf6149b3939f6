"""Stack description: materials, validation, TOML files, the Display and the command line."""

from __future__ import annotations

import numpy as np
import pytest

from layered3d.cli import main
from optimize.display import Display
from optimize.stack import MATERIALS, Slab, Stack, load_stack, parse_index


def test_named_materials_and_numbers():
    assert parse_index("glass", "f") == 1.52 and parse_index("PMMA", "f") == 1.49
    assert parse_index("air", "f") == 1.0 and parse_index(1.7, "f") == 1.7
    assert parse_index("1.33", "f") == 1.33
    assert set(MATERIALS) == {"air", "glass", "pmma"}


@pytest.mark.parametrize("value, words", [
    ("unobtainium", "unknown material"), (0.9, ">= 1"), (float("nan"), ">= 1"), (True, "number"),
    ([1.5], "number")])
def test_bad_index_names_the_field(value, words):
    with pytest.raises(ValueError, match=f"gap\\[2\\].index.*{words}|{words}") as exc:
        parse_index(value, "gap[2].index")
    assert "gap[2].index" in str(exc.value)


def test_slab_and_stack_validation():
    with pytest.raises(ValueError, match="thickness_mm"):
        Slab(-1.0)
    with pytest.raises(ValueError, match=r"gap\[1\].thickness_mm must be > 0"):
        Stack((Slab(4.0, 1.52), Slab(0.0, 1.52)))
    with pytest.raises(ValueError, match="spacer"):
        Stack.uniform(5, 0.0, "glass")
    with pytest.raises(ValueError, match="spacer index"):
        Stack.uniform(5, 4.0, "wood")


def test_uniform_stack_gives_depths_and_optical_depths():
    st = Stack.uniform(5, 4.0, "glass", cover=Slab(2.0, "glass"))
    assert st.layers == 5 and st.thickness_mm == 16.0 and st.total_mm == 18.0
    d = Display(layers=5, rows=4, cols=4, height_mm=10, width_mm=10, thickness_mm=16.0, stack=st)
    np.testing.assert_allclose(d.layer_z, [-8, -4, 0, 4, 8])
    # front surface at 10 mm; the optical gaps are 4 / 1.52, the cover 2 / 1.52
    np.testing.assert_allclose(np.diff(d.optical_layer_z), 4.0 / 1.52, rtol=1e-12)
    assert d.optical_layer_z[-1] == pytest.approx(10.0 - 2.0 / 1.52, abs=1e-12)
    assert d.front_surface_mm == 10.0 and d.refracting
    assert float(d.optical_z(20.0)) == 20.0  # air in front keeps its z
    back = Display.from_dict(d.to_dict())
    assert back == d


def test_display_rejects_a_stack_that_does_not_fit():
    st = Stack.uniform(5, 4.0, "glass")
    with pytest.raises(ValueError, match="stack holds 5 layers"):
        Display(layers=3, rows=4, cols=4, height_mm=10, width_mm=10, thickness_mm=16.0, stack=st)
    with pytest.raises(ValueError, match="sum of the stack's gaps"):
        Display(layers=5, rows=4, cols=4, height_mm=10, width_mm=10, thickness_mm=12.0, stack=st)
    with pytest.raises(ValueError, match="do not match the stack"):
        Display(layers=5, rows=4, cols=4, height_mm=10, width_mm=10, thickness_mm=16.0, stack=st,
                depths_mm=(-8, -5, 0, 4, 8))


def test_default_display_is_unchanged_by_the_stack_feature():
    d = Display(layers=3, rows=4, cols=4, height_mm=10, width_mm=10, thickness_mm=8.0)
    assert d.stack is None and not d.refracting and "stack" not in d.to_dict()
    np.testing.assert_array_equal(d.optical_layer_z, d.layer_z)
    air = Stack.uniform(3, 4.0, "air")
    da = Display(layers=3, rows=4, cols=4, height_mm=10, width_mm=10, thickness_mm=8.0, stack=air)
    np.testing.assert_array_equal(da.optical_layer_z, d.layer_z)


STACK_TOML = """
[cover]
thickness_mm = 2.0
index = "glass"

[[gap]]
thickness_mm = 4.0
index = "glass"

[[gap]]
thickness_mm = 3.0
index = 1.49

[back]
thickness_mm = 2.0
index = "pmma"
"""


def test_stack_file_round_trip(tmp_path):
    p = tmp_path / "s.toml"
    p.write_text(STACK_TOML)
    st = load_stack(p)
    assert st.layers == 3 and st.thickness_mm == 7.0
    assert st.cover == Slab(2.0, 1.52) and st.back == Slab(2.0, 1.49)
    assert [g.index for g in st.gaps] == [1.52, 1.49]
    assert Stack.from_dict(st.to_dict()) == st


@pytest.mark.parametrize("text, words", [
    ("[[gap]]\nthickness_mm = 4\ncolour = 'blue'\n", r"gap\[0\]: unknown key\(s\) colour"),
    ("[[gap]]\nindex = 'glass'\n", r"gap\[0\]: thickness_mm is required"),
    ("[[gap]]\nthickness_mm = 4\nindex = 'jelly'\n", r"gap\[0\].index: unknown material"),
    ("[[gap]]\nthickness_mm = -4\n", r"gap\[0\].thickness_mm"),
    ("[cover]\nthickness_mm = 1\nindex = 0.5\n", r"cover.index"),
    ("spacers = 3\n", r"unknown key\(s\) spacers"),
    ("[[gap]\n", "invalid TOML"),
])
def test_stack_file_errors_name_file_and_field(tmp_path, text, words):
    p = tmp_path / "bad.toml"
    p.write_text(text)
    with pytest.raises(ValueError, match=words) as exc:
        load_stack(p)
    assert "bad.toml" in str(exc.value)
    with pytest.raises(ValueError, match="cannot read"):
        load_stack(tmp_path / "missing.toml")


def test_cli_plan_reports_paraxial_error(tmp_path, capsys):
    out = tmp_path / "plan"
    code = main(["plan", "sample:oblique-grey", "--grid", "3", "3", "--resolution", "16",
                 "--spacer-mm", "3", "--spacer-index", "glass", "--out", str(out)])
    text = capsys.readouterr()
    assert code == 0, text.err
    import json
    plan = json.loads((out / "plan.json").read_text())
    err = plan["refraction"]["paraxial_error"]
    assert 0 < err["max_mm"] < 0.5 and err["max_px"] > 0
    assert "paraxial" in text.out


@pytest.mark.parametrize("argv, message", [
    (["--spacer-index", "jelly"], "unknown material"),
    (["--spacer-mm", "3", "--thickness", "10"], "conflicts with --spacer-mm"),
    (["--stack", "nope.toml"], "cannot read stack file"),
    (["--stack", "nope.toml", "--spacer-mm", "3"], "do not combine"),
])
def test_cli_stack_errors_are_one_clear_line(tmp_path, capsys, argv, message):
    code = main(["plan", "sample:oblique-grey", "--grid", "3", "3", "--resolution", "16",
                 "--out", str(tmp_path / "p"), *argv])
    assert code == 2
    assert message in capsys.readouterr().err
