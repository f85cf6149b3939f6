"""Profile fit from hand measurements: isotonic, normalised, plateaus merged, clear errors."""

from __future__ import annotations

import numpy as np
import pytest

from fab.errors import FabricationError
from fab.profile import load_profile
from fab.profile_fit import fit_channel, fit_profile, parse_measurements, read_measurements
from fab.target import wedge_values


def synthetic_csv(rng, channels=("gray",), noise=0.01, white=0.9, tmin=0.04, gamma=2.0,
                  repeats=2) -> str:
    rows = ["channel,value,transmittance,note"]
    for ch in channels:
        for v in wedge_values(21):
            for _ in range(repeats):
                t = white * (tmin + (1 - tmin) * v**gamma) * (1 + noise * rng.standard_normal())
                rows.append(f"{ch},{v:.6f},{max(t, 1e-4):.6f},")
    return "\n".join(rows) + "\n"


def test_fit_recovers_a_noisy_curve_and_is_monotone(tmp_path):
    rng = np.random.default_rng(1)
    csv = tmp_path / "m.csv"
    csv.write_text(synthetic_csv(rng, ("gray", "red", "green", "blue")))
    res = fit_profile(read_measurements(csv), load_profile("generic-inkjet"), source=str(csv))
    p = res.profile
    assert p.calibrated and set(p.tone_curves) == {"gray", "red", "green", "blue"}
    for curve in p.tone_curves.values():
        assert np.all(np.diff(curve.transmittance) > 0) and np.all(np.diff(curve.value) > 0)
        assert curve.transmittance[-1] == 1.0 and curve.value[-1] == 1.0
        v = np.linspace(0, 1, 50)
        truth = 0.04 + 0.96 * v**2
        assert np.abs(curve.transmittance_for(v) - truth).max() < 0.03
    assert p.min_transmission == pytest.approx(0.04, abs=0.01)
    # the fitted file loads back as a valid profile
    p.save(tmp_path / "fit.toml")
    q = load_profile(tmp_path / "fit.toml")
    assert q.calibrated and q.tone_curves == p.tone_curves


def test_non_monotone_readings_are_pooled_not_kept():
    readings = [(0.0, 0.05), (0.25, 0.20), (0.5, 0.15), (0.75, 0.6), (1.0, 1.0)]
    curve, diag = fit_channel(readings)
    # 0.25 and 0.5 read 0.20 and 0.15: pooled to their mean, one point at value 0.375
    assert curve.value == (0.0, 0.375, 0.75, 1.0)
    assert curve.transmittance == pytest.approx((0.05, 0.175, 0.6, 1.0))
    assert diag.points == 4 and diag.readings == 5


def test_saturated_dark_end_keeps_full_ink():
    readings = [(0.0, 0.03), (0.05, 0.03), (0.1, 0.03), (0.5, 0.3), (1.0, 0.8)]
    curve, _ = fit_channel(readings)
    assert curve.value[0] == 0.0 and curve.transmittance[0] == pytest.approx(0.03 / 0.8)


@pytest.mark.parametrize(
    "text, message",
    [
        ("", "empty file"),
        ("channel,value\n", "missing column"),
        ("channel,value,transmittance,density\n", "unknown column.*density"),
        ("channel,value,transmittance\ncyan,0.5,0.3\n", "row 2: channel 'cyan'"),
        ("channel,value,transmittance\ngray,1.5,0.3\n", r"row 2: value 1.5 outside \[0, 1\]"),
        ("channel,value,transmittance\ngray,0.5,0\n", "row 2: transmittance must be > 0"),
        ("channel,value,transmittance\ngray,x,0.3\n", "row 2: value and transmittance"),
    ],
)
def test_bad_csv(text, message):
    with pytest.raises(FabricationError, match=message):
        parse_measurements(text, "m.csv")


def test_fit_needs_white_and_variation():
    base = load_profile("default")
    with pytest.raises(FabricationError, match="white patch"):
        fit_profile({"gray": [(0.0, 0.1), (0.5, 0.5)]}, base)
    with pytest.raises(FabricationError, match="does not change"):
        fit_profile({"gray": [(0.0, 0.5), (1.0, 0.4)]}, base)
    with pytest.raises(FabricationError, match="gray wedge"):
        fit_profile({"red": [(0.0, 0.1), (1.0, 0.9)]}, base)
