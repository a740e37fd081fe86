"""bench/realism_spread.py: the seed-to-seed spread of realism ratios from a search log (docs/sumo.md,
"Seed to seed")."""

import json
import math

import pytest

from bench.realism_spread import main, spread
from cosim.sumo.realism import STAT_KEYS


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
    assert a["period_s"] == {"median": 1.1, "min": 0.9, "max": 1.3, "in_range": 2}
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


def test_cli_bad_input_exits_2(tmp_path, capsys):
    assert main(["--log", str(tmp_path / "none.jsonl")]) == 2
    assert "no such file" in capsys.readouterr().err
    p = tmp_path / "log.jsonl"
    p.write_text(json.dumps(entry("a", 0)) + "\n")
    assert main(["--log", str(p), "--names", "zz"]) == 2
    err = capsys.readouterr().err
    assert "no candidate 'zz'" in err and "\n" == err[-1] and err.count("\n") == 1
    assert main(["--log", str(p), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["a"]["all_in_range_seeds"] == 1
