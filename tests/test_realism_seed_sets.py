"""bench/realism_seed_sets.py: how often a 20-seed median of the default plant meets every realism target
(docs/results.md, "Do the SUMO drivers behave like real ones?")."""

import json
from pathlib import Path

import pytest

from bench_tools import run_tool as run_bench_tool

RESULTS = Path(__file__).resolve().parents[1] / "bench" / "results"


def run_tool(*args):
    return run_bench_tool("realism_seed_sets", *args)


def report(seeds: str) -> str:
    return str(RESULTS / f"realism-sumo-ngsim-idm-hier-seeds{seeds}.json")


def test_one_report_of_twenty_seeds_is_its_own_only_set():
    """Sets of 20 from 20 seeds are that report's seeds: the tool's check is the report's own."""
    for seeds, missed in (("0-19", []), ("100-119", ["period_s", "slow_share"])):
        rc, out, err = run_tool(report(seeds), "--draws", "3", "--json")
        assert rc == 0, err
        rep = json.loads(out)
        stored = json.loads(Path(report(seeds)).read_text())
        assert rep["seeds"] == 20 and rep["share_all_within_targets"] == (1.0 if not missed else 0.0)
        assert sorted(rep["share_missed"]) == missed and all(v == 1.0 for v in rep["share_missed"].values())
        for k, t in stored["targets"].items():
            want = t["value"]
            assert rep["pooled"][k]["pass"] == t["pass"], k
            assert rep["pooled"][k]["value"] == (None if want is None else pytest.approx(want, abs=1e-12)), k


def test_the_default_plants_pooled_seeds_are_seeded_and_partly_pass():
    rc, out, err = run_tool("--draws", "300", "--json")
    assert rc == 0, err
    rep = json.loads(out)
    assert rep["scenario"] == "sumo-ngsim-idm-hier" and rep["seeds"] == 120 and rep["pooled_all_within_targets"]
    assert 0.0 < rep["share_all_within_targets"] < 1.0 and "period_s" in rep["share_missed"]
    assert json.loads(run_tool("--draws", "300", "--json")[1]) == rep  # same seed, same sets


@pytest.mark.parametrize("args,needle", [
    (["--size", "1"], "--size 1"),
    (["--draws", "0"], "--draws 0"),
    (["missing.json"], "missing.json: no such file"),
    ([report("0-19"), str(RESULTS / "realism-sumo-ngsim-idm-hov-20seeds.json")], "2 scenarios"),
])
def test_bad_input_is_one_line_and_exit_2(args, needle):
    rc, out, err = run_tool(*args)
    assert rc == 2 and out == "" and len(err.strip().splitlines()) == 1 and needle in err, err
