"""bench/realism_coupling.py: the speed-std ratio over the acceleration-std ratio of every measured plant
(docs/results.md, "Drivers fitted hierarchically")."""

import json

import pytest

from bench_tools import run_tool as run_bench_tool


def run_tool(*args):
    return run_bench_tool("realism_coupling", *args)


def ratios(acc, spd, slow=1.0, period=1.0):
    return {"acc_std_m_s2": acc, "speed_std_kmh": spd, "slow_share": slow, "period_s": period}


def test_quotients_duplicates_and_the_wave_band(tmp_path):
    (tmp_path / "one.json").write_text(json.dumps({"scenario": "x", "ratios": ratios(0.8, 1.2)}))
    (tmp_path / "probes.json").write_text(json.dumps({"probes": [
        {"drivers": "same as one", "ratios": ratios(0.8, 1.2)},       # the plant of one.json again: counted once
        {"plant": "few waves", "ratios": ratios(1.0, 1.0, slow=0.5)},  # outside the wave band
        {"plant": "no acceleration std", "ratios": {"speed_std_kmh": 1.0}}]}))
    rc, out, err = run_tool(str(tmp_path / "one.json"), str(tmp_path / "probes.json"), "--json")
    assert rc == 0, err
    rep = json.loads(out)
    assert [p["plant"] for p in rep["plants"]] == ["one", "probes: few waves"]
    assert rep["all"]["plants"] == 2 and rep["all"]["quotient_median"] == pytest.approx((1.5 + 1.0) / 2)
    band = rep["waves_in_band"]
    assert band["plants"] == 1 and band["quotient_median"] == pytest.approx(1.5)
    assert band["acc_std_reachable_at_median"] == pytest.approx(1.18 / 1.5)


def test_a_file_that_is_not_a_result_is_refused_in_one_line(tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text("[1, 2]")
    rc, out, err = run_tool(str(bad))
    assert rc == 2 and str(bad) in err and len(err.strip().splitlines()) == 1 and "Traceback" not in err


def test_every_shipped_plant_with_waves_like_i80s_deepens_them_more_than_its_accelerations():
    """The documented finding on the shipped results: where the slow share and the wave period are I-80's,
    the speed std's ratio exceeds the acceleration std's by at least 15 % (docs/results.md: 1.15-1.53 over 22 plants)."""
    rc, out, err = run_tool("--json")
    assert rc == 0, err
    rep = json.loads(out)
    assert rep["waves_in_band"]["plants"] >= 22
    assert rep["waves_in_band"]["quotient_min"] >= 1.15
