"""bench/experiments/design_model_twin.py: the meter's range comes from the calibration's own plant, and the
law as derived lowers the speed std of the design model's own plant (docs/sumo.md, "What the design model
itself predicts")."""

import importlib.util
import json
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _twin():
    spec = importlib.util.spec_from_file_location("design_model_twin", ROOT / "bench" / "experiments" / "design_model_twin.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_meter_range_is_the_calibrations_plants():
    twin = _twin()
    presets = ROOT / "cosim" / "sumo" / "presets"
    assert twin.meter_of(presets / "sumo-ngsim-4l_calibration.json") == (1.301, 0.05, 0.25)
    assert twin.meter_of(presets / "sumo-ngsim-i80_calibration.json") == (1.345, 0.05, 0.25)


def test_as_derived_the_law_lowers_the_speed_std_and_the_meters_period_undoes_it(capsys):
    twin = _twin()
    cal = ROOT / "cosim" / "sumo" / "presets" / "sumo-ngsim-i80_calibration.json"
    assert twin.main(["--calibration", str(cal), "--seeds", "1-2", "--json"]) == 0
    rows = {(r["amplitude"], r["row"], r["scatter_veh_h"]): r for r in json.loads(capsys.readouterr().out)}
    derived, period = rows[(0.1, 1, 0.0)], rows[(0.1, 3, 0.0)]
    assert derived["diff_pct"] == pytest.approx(-22.9, abs=0.1)  # as in docs/sumo.md
    assert derived["rel_norm_final_backstepping"] < 1e-5  # finite-time convergence to the equilibrium
    assert period["diff_pct"] == pytest.approx(7.6, abs=0.1)
