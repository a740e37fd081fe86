"""bench/realism_along_road.py: each realism spot's statistics on its own (docs/results.md, "Do the SUMO
drivers behave like real ones?")."""

import json
import math

import numpy as np
import pytest

from bench.realism_along_road import along_road  # conftest puts the checkout on sys.path
from bench_tools import ROOT
from bench_tools import run_tool as run_bench_tool

RESULTS = ROOT / "bench" / "results"
STORED = RESULTS / "realism-along-road-sumo-ngsim-idm-hier.json"


def run_tool(*args):
    return run_bench_tool("realism_along_road", *args)


def test_medians_per_spot_over_seeds_and_undefined_ratios():
    rows = [{"seed": 0, "spots": [{"period_s": 1.0, "slow_share": None}, {"period_s": 2.0, "slow_share": 0.5}]},
            {"seed": 1, "spots": [{"period_s": 3.0, "slow_share": None}, {"period_s": 4.0, "slow_share": 1.5}]},
            {"seed": 2, "spots": [{"period_s": 5.0, "slow_share": None}, {"period_s": math.nan, "slow_share": 1.0}]}]
    rep = along_road(rows, spots=(0.25, 0.75), segment_length=800.0)
    assert rep["x_m"] == [200.0, 600.0] and rep["upstream_of_end_m"] == [600.0, 200.0] and rep["seeds"] == [0, 1, 2]
    assert rep["median_ratio"]["period_s"] == [3.0, 3.0]
    s = rep["median_ratio"]["slow_share"]
    assert math.isnan(s[0]) and s[1] == 1.0
    assert all(math.isnan(v) for v in rep["median_ratio"]["speed_kmh"])  # no seed has it


@pytest.mark.parametrize("args, says", [(["--seeds", "3-1"], "--seeds range '3-1' is empty"),
                                        (["--workers", "0"], "--workers 0: between 1 and 64"),
                                        (["--scenario", "no-such-plant"], "no-such-plant"),
                                        (["--out", "bench"], "--out bench: is a directory")])
def test_bad_input_is_one_line_and_exit_2(args, says):
    rc, out, err = run_tool(*args)
    assert rc == 2 and out == "" and says in err and len(err.strip().splitlines()) == 1 and "Traceback" not in err


def test_the_stored_spots_are_the_ones_cosim_sumo_realism_takes_the_median_of():
    """On every seed the median over the three spots of each ratio is the seed's ratio in the default's
    stored realism report (seeds 0-19): the same open loops, the same statistics."""
    rep = json.loads(STORED.read_text())
    realism = json.loads((RESULTS / "realism-sumo-ngsim-idm-hier-seeds0-19.json").read_text())
    want = {r["seed"]: r["ratios"] for r in realism["per_seed"]}
    assert rep["scenario"] == realism["scenario"] == "sumo-ngsim-idm-hier" and rep["complete"]
    assert rep["plant"] == realism["plant"] and rep["seeds"] == list(range(20))
    for row in rep["per_seed"]:
        for k, v in want[row["seed"]].items():
            vals = np.array([math.nan if s[k] is None else s[k] for s in row["spots"]], dtype=float)
            got = float(np.nanmedian(vals)) if np.isfinite(vals).any() else None
            assert got == (None if v is None else pytest.approx(v, rel=1e-9)), (row["seed"], k)


def test_the_waves_deepen_and_lengthen_together_as_they_travel_upstream():
    """docs/results.md: from the spot nearest the meter (300 m upstream of the segment's end) to the farthest
    (700 m), the speed std, the slow share and the period all grow (1.37 / 0.96, 1.29 / 0.72, 0.97 / 0.79),
    while the flow, conserved between the spots, stays within 1 %."""
    med = json.loads(STORED.read_text())["median_ratio"]
    near, far = 2, 0  # spots at 0.7 and 0.3 of the segment
    assert med["speed_std_kmh"][far] > 1.3 * med["speed_std_kmh"][near]
    assert med["slow_share"][far] > 1.5 * med["slow_share"][near]
    assert med["period_s"][far] > 1.15 * med["period_s"][near]
    assert max(med["flow_veh_h_lane"]) < 1.01 * min(med["flow_veh_h_lane"])


def test_a_rerun_on_the_stored_report_reuses_every_seed(tmp_path):
    """--out on a copy of the stored report: all 20 seeds are reused (no SUMO run: the tool's 120 s limit would
    not hold 20 open loops) and the medians are the stored ones."""
    out = tmp_path / "along.json"
    out.write_text(STORED.read_text())
    rc, text, err = run_tool("--seeds", "0-19", "--out", str(out), "--json")
    assert rc == 0, err
    assert json.loads(text)["median_ratio"] == json.loads(STORED.read_text())["median_ratio"]
