"""The seed-to-seed spread of realism ratios from a search log (cosim.sumo.realism_search.spread) and its
command-line tool bench/realism_spread.py (docs/sumo.md, "Seed to seed")."""

import json
import math

import pytest

from bench_tools import run_tool as run_bench_tool
from cosim.sumo.realism import STAT_KEYS
from cosim.sumo.realism_search import spread


def run_tool(*args):
    return run_bench_tool("realism_spread", *args)


def entry(name, seed, **over):
    r = {k: 1.0 for k in STAT_KEYS}
    r.update(over)
    return {"cand": {"name": name}, "seed": seed, "ratios": r}


def test_medians_ranges_and_counts():
    log = [entry("a", 0, period_s=0.5), entry("a", 1, period_s=1.1), entry("a", 2, period_s=1.3, fd_flow_cv=0.6),
           entry("b", 0), entry("a", 0, period_s=0.9)]  # seed 0 of "a" logged twice: the last counts
    rep = spread(log)
    a = rep["a"]
    assert a["seeds"] == [0, 1, 2]
    assert a["period_s"] == {"median": 1.1, "median_ci95": [0.9, 1.3], "min": 0.9, "max": 1.3, "in_range": 2}
    assert a["fd_flow_cv"]["in_range"] == 2 and a["fd_flow_cv"]["min"] == 0.6
    assert a["density_veh_km_lane"]["in_range"] == 3
    assert a["all_in_range_seeds"] == 2  # seeds 0 (0.9) and 1 (1.1); seed 2 has period 1.3 and flow cv 0.6
    assert rep["b"]["all_in_range_seeds"] == 1
    assert list(spread(log, ["b", "a"])) == ["b", "a"]
    with pytest.raises(KeyError):
        spread(log, ["c"])


def test_undefined_ratio_counts_as_out_of_range():
    rep = spread([entry("a", 0, period_s=math.nan), entry("a", 1)])
    assert rep["a"]["period_s"]["in_range"] == 1 and rep["a"]["all_in_range_seeds"] == 1
    assert rep["a"]["period_s"]["median"] == 1.0


def test_cli_bad_input_exits_2(tmp_path):
    rc, _, err = run_tool("--log", str(tmp_path / "none.jsonl"))
    assert rc == 2 and "no such file" in err
    p = tmp_path / "log.jsonl"
    p.write_text(json.dumps(entry("a", 0)) + "\n")
    rc, _, err = run_tool("--log", str(p), "--names", "zz")
    assert rc == 2
    assert "no candidate 'zz'" in err and "\n" == err[-1] and err.count("\n") == 1
    rc, out, _ = run_tool("--log", str(p), "--json")
    assert rc == 0 and json.loads(out)["a"]["all_in_range_seeds"] == 1


def test_median_interval_is_seeded_and_brackets_the_median():
    from cosim.sumo.realism import median_ci, seed_spread

    v = [0.7 + 0.02 * k for k in range(20)]
    lo, hi = median_ci(v)
    assert min(v) <= lo < 0.89 < hi <= max(v)  # median 0.89
    assert median_ci(v) == (lo, hi) and median_ci(list(reversed(v))) == (lo, hi)  # seeded, order-free
    assert all(math.isnan(x) for x in median_ci([1.0, math.nan, 2.0]))  # fewer than 3 values
    assert median_ci([1.0] * 5) == (1.0, 1.0)
    sp = seed_spread([{k: x for k in STAT_KEYS} for x in v])
    assert sp["speed_kmh"]["median_ci95"] == [lo, hi]


def test_target_confidence_says_where_the_interval_lies():
    from cosim.sumo.realism import target_confidence

    sp = {"speed_kmh": {"median_ci95": [0.9, 1.1]}, "slow_share": {"median_ci95": [0.8, 0.95]},
          "acc_std_m_s2": {"median_ci95": [0.6, 0.75]}, "period_s": {"median_ci95": [math.nan, math.nan]}}
    assert target_confidence(sp) == {"speed_kmh": "inside", "slow_share": "straddles", "acc_std_m_s2": "outside"}
